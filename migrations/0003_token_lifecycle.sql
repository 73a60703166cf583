-- Tokens can be named, listed, expired and revoked (`demsweep token list|revoke`).
-- hint: the token's first 7 characters ("ds_" and 4 hex digits, 16 bits), so that a user can
-- tell their tokens apart in a list without the list revealing them.
ALTER TABLE tokens ADD COLUMN label TEXT;
ALTER TABLE tokens ADD COLUMN hint TEXT;
ALTER TABLE tokens ADD COLUMN expires_at INTEGER;   -- Unix ms; NULL: never
ALTER TABLE tokens ADD COLUMN revoked_at INTEGER;   -- Unix ms; NULL: not revoked
