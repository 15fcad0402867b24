//! CMU motion capture files: ASF skeletons and AMC motions (Acclaim format).
//!
//! The ASF gives the channel order: the root's `order` (6 channels), then
//! every bone of `:bonedata` that has a `dof` line, in file order, with its
//! dofs in their listed order (62 channels for the CMU skeletons). An AMC
//! frame is a frame number followed by one line per bone, `name v1 v2 …`;
//! each is checked against the ASF (unknown bone, wrong number of values,
//! non-number, missing or repeated bone). CRLF and LF both work.

use crate::error::{quoted, read_file, Error, Result};
use std::path::Path;

/// Frame rate of the CMU database.
pub const CMU_RATE: f64 = 120.0;

/// A skeleton's channels.
#[derive(Debug, Clone, PartialEq)]
pub struct Skeleton {
    /// Bones in channel order: name and number of channels.
    pub bones: Vec<(String, usize)>,
    /// Channel names, `bone.dof`.
    pub channels: Vec<String>,
}

impl Skeleton {
    fn bone(&self, name: &str) -> Option<(usize, usize)> {
        let mut offset = 0;
        for (k, (b, n)) in self.bones.iter().enumerate() {
            if b == name {
                return Some((k, offset));
            }
            offset += n;
        }
        None
    }
}

/// Frames of a motion, in the skeleton's channel order.
#[derive(Debug, Clone, PartialEq)]
pub struct Motion {
    /// Channel names.
    pub channels: Vec<String>,
    /// `frames · channels` values, frame-major.
    pub values: Vec<f64>,
    /// Frames per second.
    pub rate: f64,
}

impl Motion {
    /// Number of frames.
    pub fn len(&self) -> usize {
        self.values.len() / self.channels.len().max(1)
    }

    /// No frames.
    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    /// The motion without the root translation (`root.tx/ty/tz`): the
    /// paper's 59 channels for CMU data.
    pub fn without_root_translation(&self) -> Motion {
        let keep: Vec<usize> = (0..self.channels.len())
            .filter(|&c| !matches!(self.channels[c].as_str(), "root.tx" | "root.ty" | "root.tz"))
            .collect();
        let m = self.channels.len();
        let values = self
            .values
            .chunks_exact(m)
            .flat_map(|f| keep.iter().map(move |&c| f[c]))
            .collect();
        Motion {
            channels: keep.iter().map(|&c| self.channels[c].clone()).collect(),
            values,
            rate: self.rate,
        }
    }
}

fn text(path: &Path) -> Result<String> {
    String::from_utf8(read_file(path)?).map_err(|e| {
        Error::file(
            path,
            format!(
                "not text (invalid UTF-8 at byte {})",
                e.utf8_error().valid_up_to()
            ),
        )
    })
}

/// Reads an ASF skeleton.
pub fn read_asf(path: &Path) -> Result<Skeleton> {
    parse_asf(&text(path)?, path)
}

/// Parses an ASF skeleton; `path` names the source in errors.
pub fn parse_asf(text: &str, path: &Path) -> Result<Skeleton> {
    let mut bones: Vec<(String, usize)> = Vec::new();
    let mut channels = Vec::new();
    let mut section = String::new();
    let mut root_seen = false;
    let mut name: Option<String> = None;
    let mut dofs: Vec<String> = Vec::new();
    let mut in_bone = false;
    for (k, raw) in text.lines().enumerate() {
        let line_no = k + 1;
        let line = raw.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        if let Some(rest) = line.strip_prefix(':') {
            section = rest.split_whitespace().next().unwrap_or("").to_string();
            continue;
        }
        let mut words = line.split_whitespace();
        let key = words.next().unwrap_or("");
        match section.as_str() {
            "root" if key == "order" => {
                let order: Vec<String> = words.map(|w| w.to_ascii_lowercase()).collect();
                if order.is_empty() {
                    return Err(Error::line(path, line_no, "root `order` lists no channels"));
                }
                channels.extend(order.iter().map(|o| format!("root.{o}")));
                bones.insert(0, ("root".to_string(), order.len()));
                root_seen = true;
            }
            "bonedata" => match key {
                "begin" => {
                    in_bone = true;
                    name = None;
                    dofs.clear();
                }
                "name" if in_bone => name = words.next().map(str::to_string),
                "dof" if in_bone => dofs = words.map(|w| w.to_ascii_lowercase()).collect(),
                "end" if in_bone => {
                    in_bone = false;
                    let Some(n) = name.take() else {
                        return Err(Error::line(path, line_no, "bone without a `name`"));
                    };
                    if bones.iter().any(|(b, _)| *b == n) {
                        return Err(Error::line(
                            path,
                            line_no,
                            format!("bone {n:?} defined twice"),
                        ));
                    }
                    if !dofs.is_empty() {
                        channels.extend(dofs.iter().map(|d| format!("{n}.{d}")));
                        bones.push((n, dofs.len()));
                    }
                }
                _ => {}
            },
            _ => {}
        }
    }
    if !root_seen {
        return Err(Error::file(
            path,
            "no `:root` section with an `order` line: not an ASF skeleton",
        ));
    }
    if in_bone {
        return Err(Error::file(
            path,
            "truncated: a bone `begin` without its `end`",
        ));
    }
    Ok(Skeleton { bones, channels })
}

/// Reads an AMC motion against its skeleton.
pub fn read_amc(path: &Path, skeleton: &Skeleton) -> Result<Motion> {
    parse_amc(&text(path)?, path, skeleton)
}

/// Parses an AMC motion; `path` names the source in errors.
pub fn parse_amc(text: &str, path: &Path, skeleton: &Skeleton) -> Result<Motion> {
    let m = skeleton.channels.len();
    let mut values: Vec<f64> = Vec::new();
    let mut frame: Option<(usize, usize)> = None; // (frame number, line of it)
    let mut seen = vec![false; skeleton.bones.len()];
    let mut current = vec![0.0; m];
    let finish = |frame: Option<(usize, usize)>,
                  seen: &mut Vec<bool>,
                  current: &mut Vec<f64>,
                  values: &mut Vec<f64>|
     -> Result<()> {
        if let Some((number, line)) = frame {
            if let Some(k) = seen.iter().position(|s| !s) {
                return Err(Error::line(
                    path,
                    line,
                    format!(
                        "frame {number} has no line for bone {:?}",
                        skeleton.bones[k].0
                    ),
                ));
            }
            values.extend_from_slice(current);
            seen.iter_mut().for_each(|s| *s = false);
        }
        Ok(())
    };
    let mut expected_number: Option<usize> = None;
    for (k, raw) in text.lines().enumerate() {
        let line_no = k + 1;
        let line = raw.trim();
        if line.is_empty() || line.starts_with('#') || line.starts_with(':') {
            continue;
        }
        let mut words = line.split_whitespace();
        let first = words.next().unwrap_or("");
        if let Ok(number) = first.parse::<usize>() {
            if words.next().is_some() {
                return Err(Error::line(
                    path,
                    line_no,
                    "a frame number line has more than the number",
                ));
            }
            finish(frame, &mut seen, &mut current, &mut values)?;
            if let Some(e) = expected_number {
                if number != e {
                    return Err(Error::line(
                        path,
                        line_no,
                        format!(
                            "frame {number} follows frame {}: expected {e}",
                            e.saturating_sub(1)
                        ),
                    ));
                }
            }
            let Some(next) = number.checked_add(1) else {
                return Err(Error::line(
                    path,
                    line_no,
                    format!("frame number {number} is too large"),
                ));
            };
            expected_number = Some(next);
            frame = Some((number, line_no));
            continue;
        }
        let Some((number, _)) = frame else {
            return Err(Error::line(
                path,
                line_no,
                format!("bone line {} before the first frame number", quoted(first)),
            ));
        };
        let Some((bone, offset)) = skeleton.bone(first) else {
            return Err(Error::line(
                path,
                line_no,
                format!(
                    "unknown bone {} (not in the ASF, or it has no dof)",
                    quoted(first)
                ),
            ));
        };
        if seen[bone] {
            return Err(Error::line(
                path,
                line_no,
                format!("bone {first:?} twice in frame {number}"),
            ));
        }
        seen[bone] = true;
        let n = skeleton.bones[bone].1;
        let vals: Vec<&str> = words.collect();
        if vals.len() != n {
            return Err(Error::line(
                path,
                line_no,
                format!("bone {first:?}: expected {n} values, found {}", vals.len()),
            ));
        }
        for (j, v) in vals.iter().enumerate() {
            let x: f64 = v.parse().map_err(|_| {
                Error::line(
                    path,
                    line_no,
                    format!("bone {first:?}: {} is not a number", quoted(v)),
                )
            })?;
            if !x.is_finite() {
                return Err(Error::line(
                    path,
                    line_no,
                    format!("bone {first:?}: {} is not finite", quoted(v)),
                ));
            }
            current[offset + j] = x;
        }
    }
    finish(frame, &mut seen, &mut current, &mut values)?;
    if values.is_empty() {
        return Err(Error::file(path, "no frames"));
    }
    Ok(Motion {
        channels: skeleton.channels.clone(),
        values,
        rate: CMU_RATE,
    })
}
