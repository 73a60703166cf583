-- Run specs stored once per spec: runs point at run_specs by their SHA-256 (the hash of the
-- canonical JSON, so one hash is one text). A resubmitted sweep, or sweeps that share runs,
-- store no second copy: before this, every run stored its full spec, and resubmitting a
-- sweep of polygon intruders wrote the same megabytes again each time.
CREATE TABLE run_specs (
    spec_hash   TEXT PRIMARY KEY,
    spec_json   TEXT NOT NULL              -- the canonical wire spec (SHA-256 = spec_hash)
) WITHOUT ROWID;
INSERT OR IGNORE INTO run_specs (spec_hash, spec_json) SELECT spec_hash, spec_json FROM runs;
ALTER TABLE runs DROP COLUMN spec_json;
