//! Configuration: a serde struct with defaults, optionally merged with a TOML
//! file, then `--set key=value` overrides; the result is type-checked by
//! deserialising back into the struct, and saved with every run.

use std::path::Path;

use anyhow::Result;
use serde::{de::DeserializeOwned, Serialize};
use serde_json::Value;

use crate::bad_input;

fn set_path(v: &mut Value, key: &str, val: Value, origin: &str) -> Result<()> {
    let mut cur = v;
    let parts: Vec<&str> = key.split('.').collect();
    for (k, part) in parts.iter().enumerate() {
        let obj = cur
            .as_object_mut()
            .ok_or_else(|| bad_input(format!("{origin}: '{key}' is not a table key")))?;
        if !obj.contains_key(*part) {
            let mut known: Vec<&String> = obj.keys().collect();
            known.sort();
            let known: Vec<&str> = known.iter().map(|s| s.as_str()).collect();
            return Err(bad_input(format!(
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

fn merge_toml(v: &mut Value, t: &toml::Value, prefix: &str, origin: &str) -> Result<()> {
    if let toml::Value::Table(tab) = t {
        for (k, val) in tab {
            let key = if prefix.is_empty() {
                k.clone()
            } else {
                format!("{prefix}.{k}")
            };
            if matches!(val, toml::Value::Table(_)) {
                merge_toml(v, val, &key, origin)?;
            } else {
                let j = serde_json::to_value(val).map_err(|e| bad_input(format!("{origin}: {key}: {e}")))?;
                set_path(v, &key, j, origin)?;
            }
        }
    }
    Ok(())
}

/// Parses a `--set` value: JSON (numbers, booleans, arrays) or else a string.
fn parse_value(s: &str) -> Value {
    serde_json::from_str(s).unwrap_or_else(|_| Value::String(s.to_string()))
}

/// The configuration options of every command that trains something.
#[derive(clap::Args, Clone, Debug)]
pub struct Options {
    /// TOML file of options (defaults: the command's own; every run saves the resolved configuration).
    #[arg(long)]
    pub config: Option<std::path::PathBuf>,
    /// Override one option, e.g. `--set seed=1` or `--set causal.steps=5000`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
    /// libtorch threads (results are reproducible for a fixed count).
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
}

impl Options {
    /// `defaults`, then `--config`, then each `--set`.
    pub fn resolve<T: Serialize + DeserializeOwned>(&self, defaults: T) -> Result<T> {
        resolve(defaults, self.config.as_deref(), &self.sets)
    }
}

/// `defaults`, then the TOML `file`, then each `key=value` of `sets`.
pub fn resolve<T: Serialize + DeserializeOwned>(defaults: T, file: Option<&Path>, sets: &[String]) -> Result<T> {
    let mut v = serde_json::to_value(&defaults)?;
    if let Some(f) = file {
        let text = std::fs::read_to_string(f).map_err(|e| bad_input(format!("{}: {e}", f.display())))?;
        let t: toml::Value = toml::from_str(&text)
            .map_err(|e| bad_input(format!("{}: {}", f.display(), e.to_string().replace('\n', " "))))?;
        merge_toml(&mut v, &t, "", &f.display().to_string())?;
    }
    for s in sets {
        let (k, val) = s
            .split_once('=')
            .ok_or_else(|| bad_input(format!("--set {s}: expected key=value")))?;
        set_path(&mut v, k.trim(), parse_value(val.trim()), &format!("--set {s}"))?;
    }
    serde_json::from_value(v).map_err(|e| bad_input(format!("configuration: {e}")))
}

/// The resolved configuration as TOML text (saved beside every run's outputs).
pub fn to_toml<T: Serialize>(cfg: &T) -> Result<String> {
    Ok(toml::to_string_pretty(cfg)?)
}

/// A TOML table of overrides as `--set key=value` strings (nested tables as dotted
/// keys). Values are written as JSON, strings quoted, so that `"1"` stays a string.
pub fn flatten_sets(t: &toml::Table, prefix: &str, out: &mut Vec<String>) {
    for (k, v) in t {
        let key = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match v {
            toml::Value::Table(sub) => flatten_sets(sub, &key, out),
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

    #[test]
    fn file_then_sets_override_and_errors_name_the_key() {
        let d = || Cfg {
            lr: 0.1,
            name: "a".into(),
            inner: Inner { h: 0.5 },
        };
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
        assert!(e.contains("configuration"), "{e}");
        let dir = std::env::temp_dir().join(format!("macca-cfg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("c.toml");
        std::fs::write(&f, "lr = 0.5\n[inner]\nh = 0.9\n").unwrap();
        let c = resolve(d(), Some(&f), &["lr=0.7".into()]).unwrap();
        assert_eq!((c.lr, c.inner.h), (0.7, 0.9));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn toml_sets_keep_their_types() {
        let t: toml::Table = toml::from_str("name = \"1\"\nlr = 0.5\n[inner]\nh = 2\n").unwrap();
        let mut sets = Vec::new();
        flatten_sets(&t, "", &mut sets);
        let d = Cfg {
            lr: 0.1,
            name: "a".into(),
            inner: Inner { h: 0.5 },
        };
        let c = resolve(d, None, &sets).unwrap();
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
