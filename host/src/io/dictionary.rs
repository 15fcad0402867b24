//! The dictionary on the host: owned, `f64`, read from and written to the
//! JSON interchange format and the device blob.
//!
//! JSON schema (every field but `primitives` optional):
//!
//! ```json
//! {
//!   "format": "stprim-dictionary", "version": 1,
//!   "primitives": [ {"weights": [[w_0, …, w_{D-1}], …one array per frame], "name": "walk"} ],
//!   "channel_names": ["pc1", "pc2"],
//!   "delta": 1.3,
//!   "scale": 1.0,
//!   "preprocessing": {"mean": [m_0, …, m_{M-1}], "basis": [[B_00, …, B_0(D-1)], …one row per raw channel],
//!                     "raw_channel_names": ["lfemur_rx", …]},
//!   "training": { free-form metadata }
//! }
//! ```

use crate::error::{read_file, Error, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;
use stprim_core::blob::{self, BlobView, Preprocessing as BlobPre};
use stprim_core::model::Primitives;

/// The `format` value written into JSON dictionaries.
pub const FORMAT: &str = "stprim-dictionary";

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct JsonPrimitive {
    weights: Vec<Vec<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    name: Option<String>,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct JsonPre {
    mean: Vec<f64>,
    basis: Vec<Vec<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    raw_channel_names: Option<Vec<String>>,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct JsonDict {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    format: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    version: Option<u32>,
    primitives: Vec<JsonPrimitive>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    channel_names: Option<Vec<String>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    delta: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    scale: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    preprocessing: Option<JsonPre>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    training: Option<serde_json::Value>,
}

/// Stored preprocessing: `y = Bᵀ(x − mean)`.
#[derive(Debug, Clone, PartialEq)]
pub struct Preprocessing {
    /// Mean of the raw channels (`M`).
    pub mean: Vec<f64>,
    /// Basis `B[m][d]` at `m · D + d`.
    pub basis: Vec<f64>,
    /// Names of the raw channels.
    pub raw_channel_names: Option<Vec<String>>,
}

impl Preprocessing {
    /// Raw channels `M`.
    pub fn raw_channels(&self) -> usize {
        self.mean.len()
    }

    /// Projects raw frames (`rows · M` values) to `rows · D`.
    pub fn project(&self, raw: &[f64], channels: usize) -> Vec<f64> {
        let m = self.raw_channels();
        let mut out = Vec::with_capacity(raw.len() / m * channels);
        for x in raw.chunks_exact(m) {
            let mut y = vec![0.0; channels];
            for (k, (&v, &mu)) in x.iter().zip(&self.mean).enumerate() {
                let c = v - mu;
                for (d, yd) in y.iter_mut().enumerate() {
                    *yd += self.basis[k * channels + d] * c;
                }
            }
            out.extend(y);
        }
        out
    }
}

impl Preprocessing {
    /// Back to the raw channels: `x̂ = mean + B y` for `rows · D` values.
    pub fn back_project(&self, frames: &[f64], channels: usize) -> Vec<f64> {
        let m = self.raw_channels();
        let mut out = Vec::with_capacity(frames.len() / channels.max(1) * m);
        for y in frames.chunks_exact(channels) {
            for k in 0..m {
                let b = &self.basis[k * channels..(k + 1) * channels];
                out.push(self.mean[k] + b.iter().zip(y).map(|(b, y)| b * y).sum::<f64>());
            }
        }
        out
    }
}

/// A dictionary of spatio-temporal primitives.
#[derive(Debug, Clone, PartialEq)]
pub struct Dictionary {
    /// Channels `D`.
    pub channels: usize,
    /// Lengths `Q_p`.
    pub lengths: Vec<usize>,
    /// Weights, stride `max Q · D` (see [`Dictionary::stride`]).
    pub weights: Vec<f64>,
    /// Primitive names, if any.
    pub names: Vec<Option<String>>,
    /// Channel names.
    pub channel_names: Option<Vec<String>>,
    /// Default coverage bound for encoding.
    pub delta: Option<f64>,
    /// RMS of the training data.
    pub scale: Option<f64>,
    /// Stored projection from raw channels.
    pub preprocessing: Option<Preprocessing>,
    /// Free-form training metadata.
    pub training: Option<serde_json::Value>,
}

impl Dictionary {
    /// A dictionary from per-primitive frame lists (`frames[p][q][d]`).
    pub fn from_frames(channels: usize, frames: &[Vec<Vec<f64>>]) -> Self {
        let lengths: Vec<usize> = frames.iter().map(Vec::len).collect();
        let stride = lengths.iter().copied().max().unwrap_or(0) * channels;
        let mut weights = vec![0.0; stride * frames.len()];
        for (p, prim) in frames.iter().enumerate() {
            for (q, col) in prim.iter().enumerate() {
                weights[p * stride + q * channels..p * stride + (q + 1) * channels]
                    .copy_from_slice(col);
            }
        }
        Dictionary {
            channels,
            names: vec![None; lengths.len()],
            lengths,
            weights,
            channel_names: None,
            delta: None,
            scale: None,
            preprocessing: None,
            training: None,
        }
    }

    /// Scalars between primitives in [`Dictionary::weights`].
    pub fn stride(&self) -> usize {
        self.lengths.iter().copied().max().unwrap_or(0) * self.channels
    }

    /// The core view of the primitives.
    pub fn primitives(&self) -> Primitives<'_, f64> {
        Primitives::new(self.channels, &self.lengths, &self.weights, self.stride())
            .expect("validated on construction")
    }

    /// Weights rounded to `f32`, same layout.
    pub fn weights_f32(&self) -> Vec<f32> {
        self.weights.iter().map(|&w| w as f32).collect()
    }

    /// Reads a dictionary: a blob if the file starts with the blob magic,
    /// JSON otherwise.
    pub fn load(path: &Path) -> Result<Self> {
        Self::from_bytes(&read_file(path)?, path)
    }

    /// A dictionary file's contents, JSON or blob by what they start with;
    /// errors name `path`.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Self> {
        let first = bytes.iter().find(|b| !b.is_ascii_whitespace());
        if bytes.starts_with(&blob::MAGIC) {
            Self::from_blob(bytes).map_err(|e| Error::file(path, e))
        } else if first == Some(&b'{') {
            Self::from_json(bytes, path)
        } else {
            Err(Error::file(
                path,
                format!(
                    "not a dictionary: a JSON one starts with '{{', a blob with {:?}; this file starts with {}",
                    String::from_utf8_lossy(&blob::MAGIC),
                    crate::error::quoted(&String::from_utf8_lossy(&bytes[..bytes.len().min(8)]))
                ),
            ))
        }
    }

    /// Parses the JSON form; errors name the file and line.
    pub fn from_json(bytes: &[u8], path: &Path) -> Result<Self> {
        let json: JsonDict = serde_json::from_slice(bytes).map_err(|e| {
            Error::new(format!(
                "{}:{}:{}: {}",
                path.display(),
                e.line(),
                e.column(),
                strip_position(&e.to_string())
            ))
        })?;
        let bad = |msg: String| Error::file(path, msg);
        if let Some(f) = &json.format {
            if f != FORMAT {
                return Err(bad(format!("\"format\" is {f:?}, expected {FORMAT:?}")));
            }
        }
        if let Some(v) = json.version {
            if v != 1 {
                return Err(bad(format!(
                    "\"version\" {v} is not supported (this build reads 1)"
                )));
            }
        }
        let channels = json
            .primitives
            .iter()
            .find_map(|p| p.weights.first().map(Vec::len))
            .or(json.channel_names.as_ref().map(Vec::len))
            .ok_or_else(|| {
                bad("no primitives and no channel_names: the channel count is unknown".into())
            })?;
        if channels == 0 {
            return Err(bad(
                "primitive 0, frame 0: a frame needs at least one value".into(),
            ));
        }
        let mut frames = Vec::new();
        for (p, prim) in json.primitives.iter().enumerate() {
            if prim.weights.is_empty() {
                return Err(bad(format!("primitive {p}: \"weights\" has no frames")));
            }
            for (q, col) in prim.weights.iter().enumerate() {
                if col.len() != channels {
                    return Err(bad(format!(
                        "primitive {p}, frame {q}: expected {channels} values (one per channel), found {}",
                        col.len()
                    )));
                }
            }
            frames.push(prim.weights.clone());
        }
        let mut dict = Dictionary::from_frames(channels, &frames);
        dict.names = json.primitives.iter().map(|p| p.name.clone()).collect();
        if let Some(names) = &json.channel_names {
            if names.len() != channels {
                return Err(bad(format!(
                    "\"channel_names\" has {} names, the primitives have {channels} channels",
                    names.len()
                )));
            }
        }
        dict.channel_names = json.channel_names;
        if let Some(d) = json.delta {
            if d < 0.0 {
                return Err(bad(format!("\"delta\" is {d}, expected a number ≥ 0")));
            }
        }
        dict.delta = json.delta;
        if let Some(s) = json.scale {
            if s <= 0.0 {
                return Err(bad(format!("\"scale\" is {s}, expected a number > 0")));
            }
        }
        dict.scale = json.scale;
        if let Some(pre) = json.preprocessing {
            let m = pre.mean.len();
            if m == 0 {
                return Err(bad("\"preprocessing.mean\" is empty".into()));
            }
            if pre.basis.len() != m {
                return Err(bad(format!(
                    "\"preprocessing.basis\" has {} rows, expected one per raw channel ({m})",
                    pre.basis.len()
                )));
            }
            let mut basis = Vec::with_capacity(m * channels);
            for (k, row) in pre.basis.iter().enumerate() {
                if row.len() != channels {
                    return Err(bad(format!(
                        "\"preprocessing.basis\" row {k}: expected {channels} values, found {}",
                        row.len()
                    )));
                }
                basis.extend_from_slice(row);
            }
            if let Some(n) = &pre.raw_channel_names {
                if n.len() != m {
                    return Err(bad(format!(
                        "\"preprocessing.raw_channel_names\" has {} names, expected {m}",
                        n.len()
                    )));
                }
            }
            dict.preprocessing = Some(Preprocessing {
                mean: pre.mean,
                basis,
                raw_channel_names: pre.raw_channel_names,
            });
        }
        dict.training = json.training;
        Ok(dict)
    }

    /// The JSON form, pretty-printed.
    pub fn to_json(&self) -> String {
        let json = JsonDict {
            format: Some(FORMAT.into()),
            version: Some(1),
            primitives: (0..self.lengths.len())
                .map(|p| JsonPrimitive {
                    weights: self
                        .primitives()
                        .primitive(p)
                        .chunks_exact(self.channels)
                        .map(<[f64]>::to_vec)
                        .collect(),
                    name: self.names.get(p).cloned().flatten(),
                })
                .collect(),
            channel_names: self.channel_names.clone(),
            delta: self.delta,
            scale: self.scale,
            preprocessing: self.preprocessing.as_ref().map(|pre| JsonPre {
                mean: pre.mean.clone(),
                basis: pre
                    .basis
                    .chunks_exact(self.channels)
                    .map(<[f64]>::to_vec)
                    .collect(),
                raw_channel_names: pre.raw_channel_names.clone(),
            }),
            training: self.training.clone(),
        };
        serde_json::to_string_pretty(&json).expect("serializable") + "\n"
    }

    /// The device blob (weights rounded to `f32`).
    pub fn to_blob(&self) -> Result<Vec<u8>> {
        let w = self.weights_f32();
        let prims = Primitives::new(self.channels, &self.lengths, &w, self.stride())
            .map_err(|e| Error::new(format!("cannot export: {e}")))?;
        let pre_f32 = self.preprocessing.as_ref().map(|p| {
            (
                p.mean.iter().map(|&v| v as f32).collect::<Vec<f32>>(),
                p.basis.iter().map(|&v| v as f32).collect::<Vec<f32>>(),
            )
        });
        let pre = pre_f32
            .as_ref()
            .map(|(mean, basis)| BlobPre { mean, basis });
        let contents = blob::Contents {
            primitives: &prims,
            preprocessing: pre.as_ref(),
            delta: self.delta.unwrap_or(DEFAULT_DELTA) as f32,
            scale: self.scale.unwrap_or(1.0) as f32,
        };
        let mut out = vec![0u8; contents.encoded_len()];
        contents
            .write(&mut out)
            .map_err(|e| Error::new(format!("cannot export: {e}")))?;
        Ok(out)
    }

    /// Reads a blob.
    pub fn from_blob(bytes: &[u8]) -> std::result::Result<Self, blob::BlobError> {
        let b = BlobView::parse(bytes)?;
        let d = b.channels();
        let frames: Vec<Vec<Vec<f64>>> = (0..b.primitive_count())
            .map(|p| {
                let w: Vec<f64> = b.primitive_weights(p).map(f64::from).collect();
                w.chunks_exact(d).map(<[f64]>::to_vec).collect()
            })
            .collect();
        let mut dict = Dictionary::from_frames(d, &frames);
        dict.delta = Some(f64::from(b.delta()));
        dict.scale = Some(f64::from(b.scale()));
        if b.has_preprocessing() {
            let m = b.raw_channels();
            dict.preprocessing = Some(Preprocessing {
                mean: (0..m).map(|k| f64::from(b.mean(k))).collect(),
                basis: (0..m)
                    .flat_map(|k| (0..d).map(move |c| (k, c)))
                    .map(|(k, c)| f64::from(b.basis(k, c)))
                    .collect(),
                raw_channel_names: None,
            });
        }
        Ok(dict)
    }
}

/// δ used for encoding when neither the command line nor the dictionary
/// gives one: the paper's δ_test.
pub const DEFAULT_DELTA: f64 = 1.3;

fn strip_position(msg: &str) -> String {
    match msg.rfind(" at line ") {
        Some(k) => msg[..k].to_string(),
        None => msg.to_string(),
    }
}
