-- 0009_season_reference_fix: a week that GNSS placed along the row is estimated again when
-- the plot's other weeks correct the reference's fix (canopy::estimate::reference_fix).
-- `georef` names the correction a row was registered with ('' for the raw fixes), and is
-- part of what makes an estimate "done": the newest row of a frame is the one in force, and
-- the older ones stay, as for a new calibration version.
ALTER TABLE season_estimate ADD COLUMN georef TEXT NOT NULL DEFAULT '';
DROP INDEX season_estimate_key;
CREATE UNIQUE INDEX season_estimate_key ON season_estimate (
    frame_id, ifnull(reference_frame_id, -1), params_fingerprint, calibration_version, georef
);
