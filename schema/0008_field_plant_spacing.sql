-- 0008_field_plant_spacing: the field's planting pattern, stored with the field. It sets the
-- cell a destructive sample's plants owned, their count when the sheet has none, and the
-- season's plants per m². Archives from before take the report's 0.33 m in the row and
-- 0.75 m between rows (section 2).
ALTER TABLE field ADD COLUMN plant_in_row_m REAL NOT NULL DEFAULT 0.33
    CHECK (plant_in_row_m > 0 AND plant_in_row_m < 10);
ALTER TABLE field ADD COLUMN row_spacing_m REAL NOT NULL DEFAULT 0.75
    CHECK (row_spacing_m > 0 AND row_spacing_m < 10);
