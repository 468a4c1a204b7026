-- The season (issue 6): one row per estimate of a weekly frame against its plot's bare-soil
-- reference. Rows are never updated: a new calibration version, new parameters or a new
-- reference adds rows, so every number of an old report stays traceable to what made it.
-- Rejected frames are rows too, with their reason, so "why is this week missing" has an
-- answer in the archive.
CREATE TABLE season_estimate (
    id                  INTEGER PRIMARY KEY,
    frame_id            INTEGER NOT NULL REFERENCES frame(id),
    -- NULL when the plot had no reference (then status is 'rejected').
    reference_frame_id  INTEGER REFERENCES frame(id),
    plot_id             TEXT NOT NULL REFERENCES plot(id),
    stamp_ns            INTEGER NOT NULL,
    -- Provenance: the parameters (pipeline + season) as JSON and their SHA-256 prefix,
    -- the calibration version and the haulm version that produced the row.
    params_fingerprint  TEXT NOT NULL,
    params_json         TEXT NOT NULL,
    calibration_version TEXT NOT NULL,
    haulm_version       TEXT NOT NULL,
    created_at_utc      TEXT NOT NULL,
    run_id              INTEGER REFERENCES run(id),
    status              TEXT NOT NULL CHECK (status IN ('accepted', 'rejected')),
    reason              TEXT NOT NULL DEFAULT '',
    volume_l            REAL,
    observed_area_m2    REAL,
    net_area_m2         REAL,
    dm_g                REAL,
    dm_low_g            REAL,
    dm_high_g           REAL,
    extrapolated        INTEGER,
    alignment           TEXT CHECK (alignment IS NULL OR alignment IN ('icp', 'gnss')),
    alignment_note      TEXT,
    icp_fitness         REAL,
    icp_rmse_m          REAL,
    icp_points          INTEGER,
    icp_converged       INTEGER,
    icp_correction_m    REAL,
    -- The full outcome (accepted estimate or rejection) as JSON, for tools.
    outcome_json        TEXT NOT NULL
) STRICT;

-- What makes an estimate "done": `haulm estimate` skips frames that have a row for this key.
CREATE UNIQUE INDEX season_estimate_key ON season_estimate (
    frame_id, ifnull(reference_frame_id, -1), params_fingerprint, calibration_version
);
CREATE INDEX season_estimate_series ON season_estimate (
    calibration_version, params_fingerprint, plot_id, stamp_ns
);
