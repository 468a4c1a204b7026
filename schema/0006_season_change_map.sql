-- 0006_season_change_map: the Δz raster an accepted estimate measured, with the transform it
-- was measured at, so a report draws the change the estimate used instead of reading the
-- bags and running the pipeline again. One row per accepted season_estimate row written by
-- a haulm that knows this table; older estimates have none (the report says so).
CREATE TABLE season_change_map (
    estimate_id  INTEGER PRIMARY KEY REFERENCES season_estimate(id),
    -- Grid in the field's ENU frame: south-west corner and cell size in whole millimetres.
    x0_mm        INTEGER NOT NULL,
    y0_mm        INTEGER NOT NULL,
    cell_mm      INTEGER NOT NULL CHECK (cell_mm > 0),
    nx           INTEGER NOT NULL CHECK (nx > 0),
    ny           INTEGER NOT NULL CHECK (ny > 0),
    -- 'zstd-i16le-mm': nx·ny little-endian i16 Δz in mm (scan − reference less the soil
    -- level), row-major from the south-west cell, -32768 = no column; zstd-compressed.
    encoding     TEXT NOT NULL,
    dz           BLOB NOT NULL,
    -- reference_from_scan used, row-major 4×4 JSON (NULL when the estimate had none).
    transform_json TEXT
) STRICT;
