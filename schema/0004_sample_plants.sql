-- 0004_sample_plants: how many plants a destructive sample cut (issue 6). The stand model
-- relates a sample's dry matter to the canopy of the area those plants owned, so the count
-- matters; sheets without the column (and samples imported before it) cut one plant, as in
-- the report.
ALTER TABLE sample ADD COLUMN plants INTEGER NOT NULL DEFAULT 1 CHECK (plants >= 1);
