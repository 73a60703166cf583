//! Dotted field paths over a spec's JSON form (`material.friction_pp`, `bed.width`): the
//! one place where paths are read (tables, run filters) and written (sweep grids). A grid key
//! may join several paths with `+` (`"bed.width+bed.length"`): one value set at each.

use serde_json::{Map, Value};
use std::collections::BTreeMap;

/// Flattens nested JSON objects into dotted keys; arrays and scalars are leaves.
pub fn flatten(value: &Value) -> BTreeMap<String, Value> {
    fn walk(prefix: &str, v: &Value, out: &mut BTreeMap<String, Value>) {
        match v {
            Value::Object(map) => {
                for (k, child) in map {
                    let key = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    walk(&key, child, out);
                }
            }
            leaf => {
                out.insert(prefix.to_string(), leaf.clone());
            }
        }
    }
    let mut out = BTreeMap::new();
    walk("", value, &mut out);
    out
}

/// Sets every dotted path of a grid key (`a.b` or `a.b+c.d`) to `value`.
pub fn set_paths(doc: &mut Value, key: &str, value: &Value) -> Result<(), String> {
    key.split('+')
        .try_for_each(|path| set_path(doc, path, value.clone()))
}

/// Sets `doc[a][b]… = value` for the dotted `path`, creating tables on the way.
pub fn set_path(doc: &mut Value, path: &str, value: Value) -> Result<(), String> {
    let mut cur = doc;
    let parts: Vec<&str> = path.split('.').collect();
    for (i, part) in parts.iter().enumerate() {
        let Value::Object(map) = cur else {
            return Err(format!(
                "`{}` is not a table, cannot hold `{part}`",
                parts[..i].join(".")
            ));
        };
        if i + 1 == parts.len() {
            map.insert((*part).to_string(), value);
            return Ok(());
        }
        cur = map
            .entry((*part).to_string())
            .or_insert_with(|| Value::Object(Map::new()));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn what_set_paths_writes_flatten_reads_back() {
        let mut doc = json!({ "bed": { "height": 0.02 } });
        set_paths(&mut doc, "bed.width+bed.length", &json!(0.08)).unwrap();
        set_path(&mut doc, "material.friction_pp", json!(0.3)).unwrap();
        let flat = flatten(&doc);
        assert_eq!(flat["bed.width"], json!(0.08));
        assert_eq!(flat["bed.length"], json!(0.08));
        assert_eq!(flat["bed.height"], json!(0.02));
        assert_eq!(flat["material.friction_pp"], json!(0.3));
        assert_eq!(flat.len(), 4);
        let err = set_path(&mut doc, "bed.height.x", json!(1)).unwrap_err();
        assert!(err.contains("`bed.height` is not a table"), "{err}");
    }
}
