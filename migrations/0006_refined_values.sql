-- The values a sweep's [refine] added to its axis, in the order they were added (seq 0, 1, …).
-- The runs of an added value are ordinary runs of the sweep, at points past the grid's own
-- (crate::sweep::SweepSpec::added_points); this table is what maps those points to values.
CREATE TABLE refined_values (
    sweep_id    INTEGER NOT NULL REFERENCES sweeps (id),
    seq         INTEGER NOT NULL,
    value       REAL NOT NULL,              -- in the axis' SI unit
    reason      TEXT NOT NULL CHECK (reason IN ('break', 'bend')),
    created_at  INTEGER NOT NULL,
    PRIMARY KEY (sweep_id, seq)
) WITHOUT ROWID;
