-- Checkpoints in chunks: an upload is streamed into the database and a download out of it,
-- never held whole in the server's memory (one 1 GB upload held whole took 1.9 GB), and no
-- blob comes near SQLite's limit of 1e9 bytes.
-- An upload writes its chunks under a new checkpoint_uploads row; when the body has ended,
-- one transaction points the run's checkpoints row at it and deletes the previous upload.
-- Uploads that no checkpoints row points at (a broken upload, a server killed mid-upload)
-- are deleted when the server starts.
CREATE TABLE checkpoint_uploads (
    id          INTEGER PRIMARY KEY,
    run_id      INTEGER NOT NULL REFERENCES runs (id),
    created_at  INTEGER NOT NULL
);
CREATE TABLE checkpoint_chunks (
    upload_id   INTEGER NOT NULL REFERENCES checkpoint_uploads (id) ON DELETE CASCADE,
    seq         INTEGER NOT NULL,
    data        BLOB NOT NULL,
    PRIMARY KEY (upload_id, seq)
);
-- data stays for checkpoints stored before this migration; chunked ones store x''.
ALTER TABLE checkpoints ADD COLUMN upload_id INTEGER REFERENCES checkpoint_uploads (id);
ALTER TABLE checkpoints ADD COLUMN bytes INTEGER;
