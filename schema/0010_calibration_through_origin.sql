-- 0010_calibration_through_origin: a removal line fitted through the origin (DM = b·V),
-- when the training volumes lie too far from zero to fix an intercept
-- (calibration::ols::LinearFit::fit_removal). Lines stored before it have an intercept.
ALTER TABLE calibration_version ADD COLUMN through_origin INTEGER NOT NULL DEFAULT 0;
