//! Settings of every job that trains something: a serde struct of defaults,
//! optionally merged with a TOML file, then `key=value` overrides (`--set`);
//! the result is type-checked by deserialising back into the struct.

use std::path::Path;

use serde::{de::DeserializeOwned, Serialize};
use serde_json::Value;

use crate::error::DataError;

fn bad(msg: String) -> DataError {
    DataError::Invalid(msg)
}

fn set_path(v: &mut Value, key: &str, val: Value, origin: &str) -> Result<(), DataError> {
    let mut cur = v;
    let parts: Vec<&str> = key.split('.').collect();
    for (k, part) in parts.iter().enumerate() {
        let obj = cur
            .as_object_mut()
            .ok_or_else(|| bad(format!("{origin}: '{key}' is not a table key")))?;
        if !obj.contains_key(*part) {
            let mut known: Vec<&str> = obj.keys().map(String::as_str).collect();
            known.sort();
            return Err(bad(format!(
                "{origin}: unknown key '{key}' (known: {})",
                known.join(", ")
            )));
        }
        if k + 1 == parts.len() {
            obj.insert(part.to_string(), val);
            return Ok(());
        }
        cur = obj.get_mut(*part).expect("checked");
    }
    Ok(())
}

/// One override: the key, its value and where it came from (a file or a `--set`).
type Override = (String, Value, String);

fn merge_toml(
    v: &mut Value,
    t: &toml::Value,
    prefix: &str,
    origin: &str,
    done: &mut Vec<Override>,
) -> Result<(), DataError> {
    if let toml::Value::Table(tab) = t {
        for (k, val) in tab {
            let key = if prefix.is_empty() {
                k.clone()
            } else {
                format!("{prefix}.{k}")
            };
            if matches!(val, toml::Value::Table(_)) {
                merge_toml(v, val, &key, origin, done)?;
            } else {
                let j = serde_json::to_value(val).map_err(|e| bad(format!("{origin}: {key}: {e}")))?;
                set_path(v, &key, j.clone(), origin)?;
                done.push((key, j, origin.to_string()));
            }
        }
    }
    Ok(())
}

/// Parses a `--set` value: JSON (numbers, booleans, arrays) or else a string.
fn parse_value(s: &str) -> Value {
    serde_json::from_str(s).unwrap_or_else(|_| Value::String(s.to_string()))
}

/// `defaults`, then the TOML `file`, then each `key=value` of `sets`. Errors name
/// the file or the `--set` and the key, with the keys known or the type expected.
pub fn resolve<T: Serialize + DeserializeOwned>(
    defaults: T,
    file: Option<&Path>,
    sets: &[String],
) -> Result<T, DataError> {
    let mut v = serde_json::to_value(&defaults).map_err(|e| bad(format!("configuration: {e}")))?;
    let base = v.clone();
    let mut done: Vec<Override> = Vec::new();
    if let Some(f) = file {
        let text = std::fs::read_to_string(f).map_err(|e| DataError::io(f.display(), e))?;
        let t: toml::Value =
            toml::from_str(&text).map_err(|e| bad(format!("{}: {}", f.display(), e.to_string().replace('\n', " "))))?;
        merge_toml(&mut v, &t, "", &f.display().to_string(), &mut done)?;
    }
    for s in sets {
        let (k, val) = s
            .split_once('=')
            .ok_or_else(|| bad(format!("--set {s}: expected key=value")))?;
        let (key, val, origin) = (k.trim().to_string(), parse_value(val.trim()), format!("--set {s}"));
        set_path(&mut v, &key, val.clone(), &origin)?;
        done.push((key, val, origin));
    }
    serde_json::from_value(v).map_err(|e| {
        // Name the first override that is wrong on its own, where one is.
        for (key, val, origin) in &done {
            let mut one = base.clone();
            if set_path(&mut one, key, val.clone(), origin).is_ok() {
                if let Err(e1) = serde_json::from_value::<T>(one) {
                    return bad(format!("{origin}: {key}: {e1}"));
                }
            }
        }
        bad(format!("configuration: {e}"))
    })
}

/// The value the TOML `file` or the `sets` give the top-level `key` (the last
/// one given wins, as in [`resolve`]), with where it came from; `None` where
/// neither names it.
pub(crate) fn peek(file: Option<&Path>, sets: &[String], key: &str) -> Result<Option<(Value, String)>, DataError> {
    let mut found = None;
    if let Some(f) = file {
        let text = std::fs::read_to_string(f).map_err(|e| DataError::io(f.display(), e))?;
        let t: toml::Table =
            toml::from_str(&text).map_err(|e| bad(format!("{}: {}", f.display(), e.to_string().replace('\n', " "))))?;
        if let Some(v) = t.get(key) {
            let j = serde_json::to_value(v).map_err(|e| bad(format!("{}: {key}: {e}", f.display())))?;
            found = Some((j, f.display().to_string()));
        }
    }
    for s in sets {
        if let Some((k, val)) = s.split_once('=') {
            if k.trim() == key {
                found = Some((parse_value(val.trim()), format!("--set {s}")));
            }
        }
    }
    Ok(found)
}

/// Refuses every option the TOML `file` or the `sets` give that `unused` says
/// would change nothing (naming where it came from, the key and why). A key
/// of the file whose value is the one in `defaults` is let through: a saved
/// configuration given back as `--config` lists every option, used or not,
/// and those at their defaults change nothing either way.
pub fn refuse_unused<T: Serialize>(
    defaults: &T,
    file: Option<&Path>,
    sets: &[String],
    unused: impl Fn(&str) -> Option<String>,
) -> Result<(), DataError> {
    let base = serde_json::to_value(defaults).map_err(|e| bad(format!("configuration: {e}")))?;
    let at = |key: &str| key.split('.').try_fold(&base, |v, k| v.get(k));
    if let Some(f) = file {
        let text = std::fs::read_to_string(f).map_err(|e| DataError::io(f.display(), e))?;
        let t: toml::Table =
            toml::from_str(&text).map_err(|e| bad(format!("{}: {}", f.display(), e.to_string().replace('\n', " "))))?;
        let mut flat = Vec::new();
        flatten(&t, "", &mut flat);
        for kv in flat {
            let Some((key, v)) = kv.split_once('=') else { continue };
            let value: Value = serde_json::from_str(v).unwrap_or(Value::Null);
            if at(key) == Some(&value) {
                continue;
            }
            if let Some(why) = unused(key) {
                return Err(bad(format!("{}: {key}: {why}", f.display())));
            }
        }
    }
    for s in sets {
        if let Some((k, _)) = s.split_once('=') {
            if let Some(why) = unused(k.trim()) {
                return Err(bad(format!("--set {s}: {}: {why}", k.trim())));
            }
        }
    }
    Ok(())
}

/// The value of the top-level option `key` that a command also takes as flag
/// `flag`: the flag's `value` where given, else the TOML `file`'s or a `--set`'s
/// (the last); `None` where none gives it. Given by the flag and by the file or
/// a `--set` with two values, it is refused, so that what runs is what the
/// saved configuration says.
pub fn flag_or_setting<T>(
    value: Option<T>,
    flag: &str,
    key: &str,
    file: Option<&Path>,
    sets: &[String],
) -> Result<Option<T>, DataError>
where
    T: Serialize + DeserializeOwned + PartialEq,
{
    let Some((v, origin)) = peek(file, sets, key)? else {
        return Ok(value);
    };
    let other: T = serde_json::from_value(v.clone()).map_err(|e| bad(format!("{origin}: {key}: {e}")))?;
    match value {
        Some(f) if f != other => {
            let shown = serde_json::to_value(&f).map(|j| j.to_string()).unwrap_or_default();
            Err(bad(format!(
                "{origin}: {key} = {v} disagrees with {flag} {}; give it once",
                shown.trim_matches('"')
            )))
        }
        _ => Ok(Some(other)),
    }
}

/// The resolved configuration as TOML text (saved beside a run's outputs).
pub fn to_toml<T: Serialize>(cfg: &T) -> String {
    toml::to_string_pretty(cfg).expect("a configuration serialises to TOML")
}

/// A TOML table of overrides as `key=value` strings (nested tables as dotted
/// keys). Values are written as JSON, strings quoted, so that `"1"` stays a string.
pub fn flatten(t: &toml::Table, prefix: &str, out: &mut Vec<String>) {
    for (k, v) in t {
        let key = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match v {
            toml::Value::Table(sub) => flatten(sub, &key, out),
            other => out.push(format!("{key}={}", serde_json::to_string(other).unwrap_or_default())),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Serialize, serde::Deserialize, Debug, PartialEq)]
    struct Inner {
        h: f64,
    }
    #[derive(Serialize, serde::Deserialize, Debug, PartialEq)]
    struct Cfg {
        lr: f64,
        name: String,
        inner: Inner,
    }

    fn d() -> Cfg {
        Cfg {
            lr: 0.1,
            name: "a".into(),
            inner: Inner { h: 0.5 },
        }
    }

    #[test]
    fn file_then_sets_override_and_errors_name_the_key() {
        let c = resolve(d(), None, &["lr=0.25".into(), "inner.h=0.1".into(), "name=xyz".into()]).unwrap();
        assert_eq!(
            c,
            Cfg {
                lr: 0.25,
                name: "xyz".into(),
                inner: Inner { h: 0.1 }
            }
        );
        let e = resolve(d(), None, &["lrr=1".into()]).unwrap_err().to_string();
        assert!(e.contains("unknown key 'lrr'") && e.contains("lr, name"), "{e}");
        let e = resolve(d(), None, &["lr=fast".into()]).unwrap_err().to_string();
        assert!(
            e.starts_with("--set lr=fast: lr: ") && e.contains("expected f64"),
            "{e}"
        );
        let e = resolve(d(), None, &["lr=0.3".into(), "inner.h=true".into()])
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("--set inner.h=true: inner.h: ") && e.contains("expected f64"),
            "{e}"
        );
        let dir = std::env::temp_dir().join(format!("macca-cfg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("c.toml");
        std::fs::write(&f, "lr = 0.5\n[inner]\nh = 0.9\n").unwrap();
        let c = resolve(d(), Some(&f), &["lr=0.7".into()]).unwrap();
        assert_eq!((c.lr, c.inner.h), (0.7, 0.9));
        std::fs::write(&f, "[inner]\nh = \"high\"\n").unwrap();
        let e = resolve(d(), Some(&f), &[]).unwrap_err().to_string();
        assert!(
            e.starts_with(&format!("{}: inner.h: ", f.display())) && e.contains("expected f64"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn toml_sets_keep_their_types() {
        let t: toml::Table = toml::from_str("name = \"1\"\nlr = 0.5\n[inner]\nh = 2\n").unwrap();
        let mut sets = Vec::new();
        flatten(&t, "", &mut sets);
        let c = resolve(d(), None, &sets).unwrap();
        assert_eq!(
            c,
            Cfg {
                lr: 0.5,
                name: "1".into(),
                inner: Inner { h: 2.0 }
            },
            "{sets:?}"
        );
    }
}
