//! The one checkpoint format, used by learner runs, QMIX, the behaviour tiers
//! and the causal fit: a safetensors file of named tensors and one more entry,
//! [`META`], that holds a small JSON document (counters, curve, configuration,
//! whatever the writer needs to resume) as UTF-8 bytes. Files are written
//! through a temporary and renamed by the caller (`macca_data::store::write_atomic_with`),
//! so a kill leaves the old checkpoint or the new one. safetensors orders its
//! entries by dtype and name, so the bytes depend only on the tensors and the meta.

use std::collections::HashMap;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;
use serde::Serialize;
use tch::Tensor;

/// The entry that holds the checkpoint's JSON document.
pub const META: &str = "checkpoint.meta";

/// What went wrong reading or writing a checkpoint: one line, naming the file.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {what}")]
pub struct CheckpointError {
    pub path: String,
    pub what: String,
}

fn error(path: &Path, what: impl std::fmt::Display) -> CheckpointError {
    CheckpointError {
        path: path.display().to_string(),
        what: what.to_string().replace('\n', " "),
    }
}

/// Writes `tensors` and `meta` (as JSON in [`META`]) to `path`, which should be
/// a temporary that the caller renames into place.
pub fn write(path: &Path, tensors: &[(String, Tensor)], meta: &impl Serialize) -> Result<(), CheckpointError> {
    let text = serde_json::to_vec(meta).map_err(|e| error(path, format!("cannot encode the meta: {e}")))?;
    write_meta_bytes(path, tensors, &text)
}

/// [`write`] with the meta given as its JSON text.
pub fn write_meta_bytes(path: &Path, tensors: &[(String, Tensor)], meta: &[u8]) -> Result<(), CheckpointError> {
    let meta = Tensor::from_slice(meta);
    let mut all: Vec<(&str, &Tensor)> = tensors.iter().map(|(k, t)| (k.as_str(), t)).collect();
    all.push((META, &meta));
    Tensor::write_safetensors(&all, path).map_err(|e| error(path, e))
}

/// What a policy file (a tier's actors or agent, a snapshot, a run's final
/// actors) records as its checkpoint meta: whose policy it is.
#[derive(Serialize)]
pub struct PolicyMeta<'a> {
    pub env: &'a str,
    pub policy: &'a str,
}

impl<'a> PolicyMeta<'a> {
    pub fn new(env: &'a str, policy: &'a str) -> Self {
        PolicyMeta { env, policy }
    }
}

/// A variable store's tensors, named as the store names them (shallow handles,
/// sorted by name): what networks save and load through.
pub fn variables(vs: &tch::nn::VarStore) -> Vec<(String, Tensor)> {
    let mut v: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

/// A checkpoint read back: every named tensor and the meta's bytes.
#[derive(Debug)]
pub struct Checkpoint {
    pub path: PathBuf,
    pub tensors: HashMap<String, Tensor>,
    meta: Option<Vec<u8>>,
}

impl Checkpoint {
    /// Reads `path`. The meta is taken from [`META`], or else from the first of
    /// `legacy_meta` present (the names earlier formats used); it may be absent
    /// in files written before it was kept there ([`Checkpoint::has_meta`]).
    pub fn read(path: &Path, legacy_meta: &[&str]) -> Result<Checkpoint, CheckpointError> {
        let saved = Tensor::read_safetensors(path).map_err(|e| error(path, e))?;
        let mut tensors: HashMap<String, Tensor> = saved.into_iter().collect();
        let entry = std::iter::once(META)
            .chain(legacy_meta.iter().copied())
            .find_map(|k| tensors.remove(k));
        let meta = match entry {
            Some(t) => Some(Vec::<u8>::try_from(&t).map_err(|e| error(path, format!("tensor '{META}': {e}")))?),
            None => None,
        };
        Ok(Checkpoint {
            path: path.to_path_buf(),
            tensors,
            meta,
        })
    }

    /// Tensors held in memory as a checkpoint of `path` (without a meta).
    pub fn from_tensors(path: &Path, tensors: HashMap<String, Tensor>) -> Checkpoint {
        Checkpoint {
            path: path.to_path_buf(),
            tensors,
            meta: None,
        }
    }

    pub fn has_meta(&self) -> bool {
        self.meta.is_some()
    }

    /// The meta, read as `M`; `what` names the writer in the error
    /// ("a learner run's checkpoint").
    pub fn meta<M: DeserializeOwned>(&self, what: &str) -> Result<M, CheckpointError> {
        let bytes = self
            .meta
            .as_ref()
            .ok_or_else(|| error(&self.path, format!("tensor '{META}' missing: not {what}")))?;
        serde_json::from_slice(bytes).map_err(|e| error(&self.path, format!("tensor '{META}': not {what}: {e}")))
    }

    /// The tensor `name`.
    pub fn get(&self, name: &str) -> Result<&Tensor, CheckpointError> {
        self.tensors
            .get(name)
            .ok_or_else(|| error(&self.path, format!("tensor '{name}' missing")))
    }

    /// Copies the saved tensors into `targets` (shallow handles on the live
    /// tensors, named as they were saved), each checked for presence, shape
    /// and dtype first; `what` names the holder in the error ("learner").
    pub fn load_into(&self, targets: &[(String, Tensor)], what: &str) -> Result<(), CheckpointError> {
        for (name, t) in targets {
            let s = self.get(name)?;
            if s.size() != t.size() || s.kind() != t.kind() {
                return Err(error(
                    &self.path,
                    format!(
                        "tensor '{name}' has shape {:?} ({:?}), the configured {what} needs {:?} ({:?})",
                        s.size(),
                        s.kind(),
                        t.size(),
                        t.kind()
                    ),
                ));
            }
        }
        tch::no_grad(|| {
            for (name, t) in targets {
                t.shallow_clone().copy_(&self.tensors[name]);
            }
        });
        Ok(())
    }
}

/// The meta of the checkpoint at `path`, read through the safetensors header
/// alone (the tensors are not loaded); `None` when the file is absent, is not
/// a checkpoint, or holds another document.
pub fn read_meta<M: DeserializeOwned>(path: &Path) -> Option<M> {
    let mut f = std::fs::File::open(path).ok()?;
    let mut n = [0u8; 8];
    f.read_exact(&mut n).ok()?;
    let n = u64::from_le_bytes(n);
    if n > 100_000_000 {
        return None;
    }
    let mut header = vec![0u8; n as usize];
    f.read_exact(&mut header).ok()?;
    let header: serde_json::Value = serde_json::from_slice(&header).ok()?;
    let at = header[META]["data_offsets"].as_array()?;
    let (a, b) = (at.first()?.as_u64()?, at.get(1)?.as_u64()?);
    f.seek(SeekFrom::Start(8 + n + a)).ok()?;
    let mut bytes = vec![0u8; b.checked_sub(a)? as usize];
    f.read_exact(&mut bytes).ok()?;
    serde_json::from_slice(&bytes).ok()
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Kind;

    #[derive(Serialize, serde::Deserialize, PartialEq, Debug)]
    struct Meta {
        round: usize,
        name: String,
    }

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("macca-checkpoint-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d.join("ck.safetensors")
    }

    #[test]
    fn round_trip_of_tensors_and_meta_and_the_header_alone() {
        let p = tmp("round-trip");
        let w = Tensor::from_slice(&[1.0f32, 2.0, 3.0, 4.0]).view([2, 2]);
        let steps = Tensor::from_slice(&[7i64]);
        let meta = Meta {
            round: 3,
            name: "x".into(),
        };
        write(
            &p,
            &[("net.w".into(), w.shallow_clone()), ("steps".into(), steps)],
            &meta,
        )
        .unwrap();
        assert_eq!(
            read_meta::<Meta>(&p),
            Some(Meta {
                round: 3,
                name: "x".into()
            })
        );
        let ck = Checkpoint::read(&p, &[]).unwrap();
        assert_eq!(ck.meta::<Meta>("a test checkpoint").unwrap(), meta);
        assert_eq!(ck.tensors.len(), 2, "the meta is not one of the tensors");
        let live = Tensor::zeros([2, 2], (Kind::Float, tch::Device::Cpu));
        ck.load_into(&[("net.w".into(), live.shallow_clone())], "test net")
            .unwrap();
        assert_eq!(Vec::<f32>::try_from(live.view([-1])).unwrap(), vec![1.0, 2.0, 3.0, 4.0]);
        // Written twice, the bytes are the same, whatever the order of the tensors.
        let a = std::fs::read(&p).unwrap();
        write(
            &p,
            &[("steps".into(), Tensor::from_slice(&[7i64])), ("net.w".into(), w)],
            &meta,
        )
        .unwrap();
        assert_eq!(a, std::fs::read(&p).unwrap());
    }

    #[test]
    fn wrong_shape_kind_missing_tensor_or_meta_are_one_line_errors() {
        let p = tmp("errors");
        write(
            &p,
            &[("w".into(), Tensor::zeros([3], (Kind::Float, tch::Device::Cpu)))],
            &3usize,
        )
        .unwrap();
        let ck = Checkpoint::read(&p, &[]).unwrap();
        let live = Tensor::zeros([4], (Kind::Float, tch::Device::Cpu));
        let e = ck
            .load_into(&[("w".into(), live.shallow_clone())], "net")
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            format!(
                "{}: tensor 'w' has shape [3] (Float), the configured net needs [4] (Float)",
                p.display()
            )
        );
        let e = ck
            .load_into(&[("v".into(), live.shallow_clone())], "net")
            .unwrap_err()
            .to_string();
        assert_eq!(e, format!("{}: tensor 'v' missing", p.display()));
        assert!(ck
            .meta::<Meta>("a run's checkpoint")
            .unwrap_err()
            .to_string()
            .contains("not a run's checkpoint"));
        // Nothing is copied when any target is refused.
        let one = Tensor::ones([3], (Kind::Float, tch::Device::Cpu));
        let e = ck.load_into(&[("w".into(), one.shallow_clone()), ("v".into(), live)], "net");
        assert!(e.is_err());
        assert_eq!(f64::try_from(one.sum(Kind::Double)).unwrap(), 3.0);
        // A file written without a meta (the older formats) reads, and says so.
        Tensor::write_safetensors(&[("w", Tensor::zeros([3], (Kind::Float, tch::Device::Cpu)))], &p).unwrap();
        let ck = Checkpoint::read(&p, &[]).unwrap();
        assert!(!ck.has_meta());
        assert_eq!(read_meta::<Meta>(&p), None);
        std::fs::write(&p, b"not a checkpoint").unwrap();
        assert!(Checkpoint::read(&p, &[])
            .unwrap_err()
            .to_string()
            .starts_with(&p.display().to_string()));
    }
}
