//! The OpenAPI 3.1 document served at `/api/v1/openapi.json`, written out by hand: the API
//! is small, and a hand-kept document avoids a derive macro on every handler.

use serde_json::{json, Value};

fn op(summary: &str, role: &str) -> Value {
    json!({
        "summary": summary,
        "security": [{ "bearer": [] }],
        "x-role": role,
        "responses": {
            "200": { "description": "OK" },
            "401": { "description": "no or unknown token", "content": { "application/json": { "schema": { "$ref": "#/components/schemas/Error" } } } },
            "403": { "description": "wrong role" },
            "404": { "description": "not found" },
            "409": { "description": "the lease is not current" },
            "422": { "description": "invalid input: `field` and `rule` name what is wrong" }
        }
    })
}

fn id_param(name: &str) -> Value {
    json!([{ "name": name, "in": "path", "required": true, "schema": { "type": "integer" } }])
}

/// The document.
pub fn document() -> Value {
    let mut create = op(
        "Create a sweep from a SweepSpec (201 with id and run count)",
        "submit",
    );
    create["requestBody"] = json!({ "required": true, "content": { "application/json": { "schema": { "$ref": "#/components/schemas/SweepSpec" } } } });
    json!({
        "openapi": "3.1.0",
        "info": { "title": "demsweep", "version": env!("CARGO_PKG_VERSION"),
                  "description": "Parameter sweeps of quasistatic granular penetration (README, section The service)." },
        "components": {
            "securitySchemes": { "bearer": { "type": "http", "scheme": "bearer" } },
            "schemas": {
                "Error": { "type": "object", "properties": {
                    "error": { "type": "string" }, "field": { "type": "string" }, "rule": { "type": "string" } },
                    "required": ["error"] },
                "SweepSpec": { "type": "object", "additionalProperties": false, "required": ["name"], "properties": {
                    "name": { "type": "string" },
                    "base": { "type": "object", "description": "a partial run spec (docs/model.md)" },
                    "grid": { "type": "object", "additionalProperties": { "type": "array" },
                              "description": "dotted field path -> values; Cartesian product" },
                    "recompute": { "type": "boolean", "default": false } } }
            }
        },
        "paths": {
            "/sweeps": {
                "post": create,
                "get": op("List sweeps, newest first (limit, offset)", "submit")
            },
            "/sweeps/{id}": { "parameters": id_param("id"), "get": op("A sweep: spec, counts by state, progress, ETA", "submit") },
            "/sweeps/{id}/cancel": { "parameters": id_param("id"), "post": op("Cancel a sweep", "submit") },
            "/runs": { "get": op("Runs of ?sweep=ID, filtered by state and by dotted spec fields (limit, offset)", "submit") },
            "/runs/{id}": { "parameters": id_param("id"), "get": op("One run: spec, state, attempts, metrics, fit", "submit") },
            "/runs/{id}/curve": { "parameters": id_param("id"), "get": op("The curve; Accept: text/csv gives curve.csv", "submit") },
            "/tables/k-mu": { "get": op("K(mu) table of ?sweep=ID (format=json|md|csv, or Accept: text/csv)", "submit") },
            "/tables/field": { "get": op("K against any swept ?field= of ?sweep=ID", "submit") },
            "/workers": { "get": op("Workers, last seen, what they run", "submit") },
            "/leases": { "post": op("Claim a run (204 when none is claimable)", "work") },
            "/leases/{lease}/heartbeat": { "post": op("Progress; extends the lease; answers continue or cancel", "work") },
            "/leases/{lease}/checkpoint": {
                "put": op("Upload the run's checkpoint (octet-stream)", "work"),
                "get": op("Download the run's last checkpoint", "work") },
            "/leases/{lease}/complete": { "post": op("Finish: curve CSV and run record (409 when the lease is stale)", "work") },
            "/leases/{lease}/fail": { "post": op("Report a failed attempt", "work") },
            "/leases/{lease}/release": { "post": op("Give the lease back (shutdown)", "work") }
        }
    })
}
