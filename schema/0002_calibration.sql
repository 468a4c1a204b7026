-- 0002_calibration: destructive samples and the calibrations fitted on them (issue 5). A
-- sample is a before/after pair of archived bags around cutting plants in a plot, with the
-- lab's weights. A calibration version is one volume → dry-matter fit; a refit adds a version
-- and never overwrites one, so every estimate stays traceable to the version it used. The
-- newest version is the current one. A sample footprint is the ground the removal left bare,
-- so a plot's season series can mask it and a harvest does not read as a growth collapse.

CREATE TABLE sample (
    sample_id          TEXT PRIMARY KEY,
    plot_id            TEXT NOT NULL REFERENCES plot(id),
    date               TEXT NOT NULL CHECK (date GLOB '[0-9][0-9][0-9][0-9]-[0-9][0-9]-[0-9][0-9]'),
    fresh_weight_g     REAL NOT NULL CHECK (fresh_weight_g >= 0),
    dry_weight_g       REAL NOT NULL CHECK (dry_weight_g >= 0 AND dry_weight_g <= fresh_weight_g),
    before_bag_sha256  TEXT NOT NULL REFERENCES bag(sha256),
    after_bag_sha256   TEXT NOT NULL REFERENCES bag(sha256),
    -- A fixed train/test assignment from the sheet; NULL: decided by `calibrate`.
    split              TEXT CHECK (split IN ('train', 'test')),
    note               TEXT,
    source_csv         TEXT NOT NULL,
    source_line        INTEGER NOT NULL,
    imported_at_utc    TEXT NOT NULL,
    run_id             INTEGER REFERENCES run(id)
) STRICT;
CREATE INDEX sample_plot_date ON sample(plot_id, date);

-- One fit. The columns are what applying it needs (line, standard errors, covariance inputs,
-- fitted volume range) and what people compare (metrics); detail_json is the whole
-- CalibrationVersion as JSON: every candidate's LOOCV score, the unsegmented comparison,
-- per-sample predictions, the search grid and the pipeline parameters.
CREATE TABLE calibration_version (
    version             INTEGER PRIMARY KEY,
    created_at_utc      TEXT NOT NULL,
    haulm_version       TEXT NOT NULL,
    exgr_th             REAL NOT NULL,
    c_th                REAL NOT NULL,
    volume_method       TEXT NOT NULL CHECK (volume_method IN ('sum_of_columns', 'convex_hull')),
    small_clusters      INTEGER NOT NULL CHECK (small_clusters IN (0, 1)),
    slope_g_per_l       REAL NOT NULL CHECK (slope_g_per_l > 0),
    intercept_g         REAL NOT NULL,
    se_slope_g_per_l    REAL NOT NULL,
    se_intercept_g      REAL NOT NULL,
    sigma_g             REAL NOT NULL,
    n_train             INTEGER NOT NULL CHECK (n_train >= 3),
    volume_mean_l       REAL NOT NULL,
    sxx_l2              REAL NOT NULL CHECK (sxx_l2 > 0),
    volume_min_l        REAL NOT NULL,
    volume_max_l        REAL NOT NULL,
    loocv_rmse_g        REAL NOT NULL,
    train_r2            REAL,
    train_rmse_g        REAL,
    n_test              INTEGER NOT NULL,
    test_r2             REAL,
    test_rmse_g         REAL,
    detail_json         TEXT NOT NULL,
    run_id              INTEGER REFERENCES run(id)
) STRICT;

-- Which samples a version used, held out or excluded (with the reason), and what it said
-- about each.
CREATE TABLE calibration_sample (
    version       INTEGER NOT NULL REFERENCES calibration_version(version),
    sample_id     TEXT NOT NULL REFERENCES sample(sample_id),
    role          TEXT NOT NULL CHECK (role IN ('train', 'test', 'excluded')),
    reason        TEXT CHECK ((role = 'excluded') = (reason IS NOT NULL)),
    volume_l      REAL,
    predicted_g   REAL,
    low_g         REAL,
    high_g        REAL,
    PRIMARY KEY (version, sample_id)
) STRICT;

-- The removed area of a sample: the convex hull of its segmented change cloud, measured with
-- the segmentation of `version` (the latest calibrate that measured it). ring_local_json is
-- [[east_m, north_m], ...] in the field frame, closed; NULL when the scan had no GNSS fix or
-- heading, in which case only the ground-frame ring (x right, y forward, metres) is known.
CREATE TABLE sample_footprint (
    sample_id         TEXT PRIMARY KEY REFERENCES sample(sample_id),
    plot_id           TEXT NOT NULL REFERENCES plot(id),
    date              TEXT NOT NULL,
    area_m2           REAL NOT NULL CHECK (area_m2 >= 0),
    ring_local_json   TEXT,
    ring_ground_json  TEXT NOT NULL,
    version           INTEGER NOT NULL REFERENCES calibration_version(version),
    computed_at_utc   TEXT NOT NULL
) STRICT;
CREATE INDEX sample_footprint_plot ON sample_footprint(plot_id, date);
