-- 0007_sample_change_cache: the samples' change clouds as calibrate computed them, so a
-- re-run after a sheet adds samples computes only the new ones. The key is the SHA-256 of
-- both bags' content hashes, both frames' stamps, haulm's version and the pipeline
-- parameters the change cloud depends on (every stage but segmentation and volume); rows of
-- other parameters are deleted when new ones are stored (calibration::cache).
CREATE TABLE sample_change_cache (
    key_sha256        TEXT PRIMARY KEY,
    -- SHA-256 of the parameters (with haulm's version) the cloud was computed with.
    params_sha256     TEXT NOT NULL,
    before_bag_sha256 TEXT NOT NULL,
    before_stamp_ns   INTEGER NOT NULL,
    after_bag_sha256  TEXT NOT NULL,
    after_stamp_ns    INTEGER NOT NULL,
    haulm_version     TEXT NOT NULL,
    -- Points of the change cloud (QA; the blob holds them).
    points            INTEGER NOT NULL CHECK (points >= 0),
    -- 'hcc1-le': the change cloud, unsegmented volume, ICP RMSE, top view and the after
    -- frame's pose, floats as little-endian bits; zstd-compressed.
    cloud             BLOB NOT NULL,
    created_utc       TEXT NOT NULL
) STRICT;
