-- voxtet job store on PostgreSQL, schema version 2 (as
-- migrations/002_tokens.sql): the token lifecycle.
--
-- A token (a row of tokens, the tenant) now has one or more secrets: the
-- current one (expires_ms NULL) and, after `voxtetd token rotate`, the
-- previous ones until their grace period ends.  `voxtetd token revoke`
-- sets revoked_ms: every secret of the token is refused from then on; its
-- volumes and jobs stay (an operator removes them).  last_used_ms is the
-- last successful authentication, written at most once a minute.  A name
-- belongs to one live token: names repeated before this version get their
-- id appended (the oldest keeps the name).

ALTER TABLE tokens ADD COLUMN revoked_ms BIGINT;
ALTER TABLE tokens ADD COLUMN last_used_ms BIGINT;

CREATE TABLE token_secrets (
    hash TEXT PRIMARY KEY,              -- SHA-256 of the secret, hex; never the secret
    token_id BIGINT NOT NULL REFERENCES tokens(id),
    created_ms BIGINT NOT NULL,
    expires_ms BIGINT                   -- NULL: current; else valid until then
);
CREATE INDEX token_secrets_by_token ON token_secrets(token_id);

INSERT INTO token_secrets(hash, token_id, created_ms)
    SELECT hash, id, created_ms FROM tokens;

-- tokens.hash keeps the first secret (it stays NOT NULL UNIQUE); a new
-- token's first secret is entered here by the same insert.
CREATE FUNCTION tokens_first_secret() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
    INSERT INTO token_secrets(hash, token_id, created_ms)
        VALUES (NEW.hash, NEW.id, NEW.created_ms);
    RETURN NULL;
END;
$$;
CREATE TRIGGER tokens_first_secret AFTER INSERT ON tokens
    FOR EACH ROW EXECUTE FUNCTION tokens_first_secret();

UPDATE tokens SET name = name || '-' || id
    WHERE id NOT IN (SELECT min(id) FROM tokens GROUP BY name);
CREATE UNIQUE INDEX tokens_live_name ON tokens(name) WHERE revoked_ms IS NULL;
