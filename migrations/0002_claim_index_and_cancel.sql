-- Claims in constant time: the next queued run by id, and the oldest expired lease, each
-- from its own partial index (the old claim sorted every claimable row under the write lock).
CREATE INDEX runs_queued ON runs (id) WHERE state = 'queued';
CREATE INDEX runs_leased_expiry ON runs (lease_expires) WHERE state = 'leased';

-- A queued run always belongs to an active sweep (cancel, release, fail and expiry keep it
-- so); before this migration a release or fail after a cancel queued runs that no claim
-- could ever take.
UPDATE runs SET state = 'cancelled', lease_token = NULL, lease_expires = NULL
WHERE state = 'queued' AND sweep_id IN (SELECT id FROM sweeps WHERE state = 'cancelled');
