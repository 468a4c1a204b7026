-- 0001_init: the season archive's first shape. A field (its local metric frame), its plots,
-- the bags stored under their SHA-256, every frame with where the camera was and which plot
-- it shows, each plot's bare-soil reference (history kept), and a log of runs. Columns carry
-- their units in their names so any SQLite client can make sense of the numbers.

-- The field's local east-north-up frame, fixed at the first plots import (centre of the
-- plots' extent). Every *_east_m / *_north_m column in the archive is in this frame.
CREATE TABLE field (
    id              INTEGER PRIMARY KEY CHECK (id = 1),
    origin_lat_deg  REAL NOT NULL,
    origin_lon_deg  REAL NOT NULL,
    origin_alt_m    REAL NOT NULL,
    created_at_utc  TEXT NOT NULL
) STRICT;

-- A plot: its polygon as imported (GeoJSON geometry text, WGS84 lon/lat, closed ring) and
-- the same ring in the field frame ([[east_m, north_m], ...] JSON), which is what frames are
-- matched against.
CREATE TABLE plot (
    id                      TEXT PRIMARY KEY,
    name                    TEXT NOT NULL,
    role                    TEXT NOT NULL,
    polygon_wgs84_geojson   TEXT NOT NULL,
    polygon_local_json      TEXT NOT NULL,
    area_m2                 REAL NOT NULL CHECK (area_m2 > 0),
    centroid_east_m         REAL NOT NULL,
    centroid_north_m        REAL NOT NULL,
    imported_at_utc         TEXT NOT NULL
) STRICT;

-- One row per command run that changed or read the archive: what, with which parameters,
-- by which haulm, and how it ended (NULL finished/outcome: still running, or killed).
CREATE TABLE run (
    id               INTEGER PRIMARY KEY,
    command          TEXT NOT NULL,
    haulm_version    TEXT NOT NULL,
    params_json      TEXT NOT NULL,
    started_at_utc   TEXT NOT NULL,
    finished_at_utc  TEXT,
    outcome          TEXT
) STRICT;

-- A stored bag: bags/<sha256>.mcap holds its bytes. topics_json names the topics its frames
-- were read from (the same for every frame of a bag).
CREATE TABLE bag (
    sha256           TEXT PRIMARY KEY CHECK (length(sha256) = 64),
    size_bytes       INTEGER NOT NULL CHECK (size_bytes >= 0),
    original_name    TEXT NOT NULL,
    original_path    TEXT NOT NULL,
    kind             TEXT NOT NULL CHECK (kind IN ('weekly', 'reference', 'sample')),
    topics_json      TEXT NOT NULL,
    frame_count      INTEGER NOT NULL,
    first_stamp_ns   INTEGER,
    last_stamp_ns    INTEGER,
    ingested_at_utc  TEXT NOT NULL,
    run_id           INTEGER REFERENCES run(id)
) STRICT;

-- A frame (one colour + depth capture). Position columns are NULL when the bag had no usable
-- GNSS fix at the frame's stamp; plot_id is NULL when the camera was over no plot.
CREATE TABLE frame (
    id                    INTEGER PRIMARY KEY,
    bag_sha256            TEXT NOT NULL REFERENCES bag(sha256),
    frame_index           INTEGER NOT NULL,
    stamp_ns              INTEGER NOT NULL,
    lat_deg               REAL,
    lon_deg               REAL,
    alt_m                 REAL,
    horizontal_sigma_m    REAL,
    east_m                REAL,
    north_m               REAL,
    heading_rad           REAL,
    heading_sigma_rad     REAL,
    heading_quality       TEXT NOT NULL CHECK (heading_quality IN ('good', 'poor', 'unknown')),
    plot_id               TEXT REFERENCES plot(id),
    valid_depth_fraction  REAL NOT NULL CHECK (valid_depth_fraction BETWEEN 0 AND 1),
    UNIQUE (bag_sha256, frame_index)
) STRICT;
CREATE INDEX frame_plot_stamp ON frame(plot_id, stamp_ns);
CREATE INDEX frame_stamp ON frame(stamp_ns);

-- A plot's bare-soil reference frame. Setting a new one supersedes the current one; the
-- history stays. At most one current (superseded_at_utc IS NULL) per plot.
CREATE TABLE reference (
    id                 INTEGER PRIMARY KEY,
    plot_id            TEXT NOT NULL REFERENCES plot(id),
    frame_id           INTEGER NOT NULL REFERENCES frame(id),
    distance_m         REAL NOT NULL,
    since_utc          TEXT NOT NULL,
    superseded_at_utc  TEXT,
    run_id             INTEGER REFERENCES run(id)
) STRICT;
CREATE UNIQUE INDEX reference_one_current ON reference(plot_id) WHERE superseded_at_utc IS NULL;
CREATE INDEX reference_frame ON reference(frame_id);
