-- What must be decided for a sweep after one of its runs ended (replicates: does its point
-- need another seed; refine: does the axis need another value; and whether the sweep has
-- finished). A row is written in the same transaction as the ending (a completion, a twin
-- answered from the cache, a failure for good, an expiry, a sweep answered at creation); the
-- server's scheduler takes the rows in order, decides from the sweep's state as it is then,
-- and deletes them. A server killed between the two finds them at start; a sweep is
-- finished only when no run is open and no row of it is left.
CREATE TABLE decisions (
    sweep_id    INTEGER NOT NULL REFERENCES sweeps (id),
    idx         INTEGER NOT NULL,           -- the run's position in its sweep (its point follows)
    created_at  INTEGER NOT NULL,
    PRIMARY KEY (sweep_id, idx)
) WITHOUT ROWID;
CREATE INDEX decisions_order ON decisions (created_at, sweep_id, idx);
