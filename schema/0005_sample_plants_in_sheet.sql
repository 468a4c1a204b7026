-- 0005_sample_plants_in_sheet: whether the sheet gave the plants count. A sheet without the
-- `plants` column leaves `plants` at 1; calibrate then infers the count from the cut's
-- footprint and the field's plant spacing, and says so. Samples imported before this
-- migration keep the count they were stored with (as given).
ALTER TABLE sample ADD COLUMN plants_in_sheet INTEGER NOT NULL DEFAULT 1
    CHECK (plants_in_sheet IN (0, 1));
