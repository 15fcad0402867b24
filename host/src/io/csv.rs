//! The CSV files of the CLI: frames (one frame a row), masks (one 0/1 a row)
//! and activations (`primitive,onset,strength`).
//!
//! Rows are comma-separated (or, without a comma, separated by spaces or
//! tabs, as `numpy.savetxt` writes); spaces around values are ignored,
//! blank lines are skipped, CRLF and LF both work. A first row that is not all numbers is
//! a header (channel names for frames).

use crate::error::{quoted, read_file, Error, Result};
use std::fmt::Write as _;
use std::path::Path;

/// Frames read from a CSV file.
#[derive(Debug, Clone, PartialEq)]
pub struct Frames {
    /// Values per frame.
    pub channels: usize,
    /// `rows · channels` values, frame-major.
    pub values: Vec<f64>,
    /// Header names, if the file had a header.
    pub names: Option<Vec<String>>,
    /// Frames with a gap (a value that is NaN or empty, held as NaN): each
    /// frame's index and the line (or row) it came from.
    pub gaps: Vec<Gap>,
}

/// A frame with a value missing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Gap {
    /// Frame index.
    pub frame: usize,
    /// Line (CSV) or row (NumPy) it came from, from 1.
    pub line: usize,
    /// The first missing value's column, from 1.
    pub column: usize,
}

impl Frames {
    /// Number of frames.
    pub fn len(&self) -> usize {
        self.values.len() / self.channels.max(1)
    }

    /// No frames at all.
    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    /// The frames to encode: `mask` (from `mask_path`), with the frames
    /// that have gaps marked missing, or `None` when every frame is
    /// observed. A gap in a frame the mask keeps is an error, and the
    /// values of missing frames become 0 (they do not enter the objective).
    pub fn observed(
        &mut self,
        path: &Path,
        mask: Option<(Vec<bool>, &Path)>,
    ) -> Result<Option<Vec<bool>>> {
        let n = self.len();
        let mut keep = match mask {
            Some((m, mask_path)) => {
                if m.len() != n {
                    return Err(Error::file(
                        mask_path,
                        format!(
                            "{} mask rows, but {} has {n} frames",
                            m.len(),
                            path.display()
                        ),
                    ));
                }
                if let Some(g) = self.gaps.iter().find(|g| m[g.frame]) {
                    return Err(Error::line(
                        path,
                        g.line,
                        format!(
                            "column {}: no value (NaN or empty), but {} marks frame {} observed",
                            g.column,
                            mask_path.display(),
                            g.frame
                        ),
                    ));
                }
                Some(m)
            }
            None if self.gaps.is_empty() => None,
            None => Some(vec![true; n]),
        };
        if let Some(k) = keep.as_mut() {
            for g in &self.gaps {
                k[g.frame] = false;
            }
        }
        let c = self.channels.max(1);
        if let Some(k) = &keep {
            for (row, &kept) in self.values.chunks_exact_mut(c).zip(k) {
                if !kept {
                    row.fill(0.0);
                }
            }
        }
        Ok(keep)
    }

    /// An error when a frame has a gap (for what needs every frame).
    pub fn complete(&self, path: &Path) -> Result<()> {
        match self.gaps.first() {
            Some(g) => Err(Error::line(
                path,
                g.line,
                format!(
                    "column {}: no value (NaN or empty): training needs every frame \
                     (frames with gaps can be encoded and streamed)",
                    g.column
                ),
            )),
            None => Ok(()),
        }
    }
}

fn text(path: &Path) -> Result<String> {
    let bytes = read_file(path)?;
    String::from_utf8(bytes).map_err(|e| {
        Error::file(
            path,
            format!("not UTF-8 text (byte {})", e.utf8_error().valid_up_to()),
        )
    })
}

fn is_number(s: &str) -> bool {
    s.trim().parse::<f64>().is_ok()
}

/// Reads frames; `expected` channel counts, when given, are the only ones
/// accepted (e.g. `[D]`, or `[D, M]` when raw frames may be projected).
pub fn read_frames(path: &Path, expected: &[usize]) -> Result<Frames> {
    parse_frames(&text(path)?, path, expected)
}

/// [`read_frames`] of a file's text (`path` names it in errors).
pub fn parse_frames(text: &str, path: &Path, expected: &[usize]) -> Result<Frames> {
    let mut channels = 0;
    let mut values = Vec::new();
    let mut names = None;
    let mut gaps = Vec::new();
    let mut first = true;
    for (k, line) in text.lines().enumerate() {
        let line_no = k + 1;
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        // Commas, or (numpy.savetxt's default) spaces and tabs.
        let fields: Vec<&str> = if line.contains(',') {
            line.split(',').map(str::trim).collect()
        } else {
            line.split_whitespace().collect()
        };
        if first {
            first = false;
            let header = !fields.iter().all(|f| is_number(f));
            channels = fields.len();
            if !expected.is_empty() && !expected.contains(&channels) {
                let what = if header {
                    format!(
                        "header has {channels} columns, expected {}",
                        alternatives(expected)
                    )
                } else {
                    format!(
                        "expected {} comma-separated values, found {channels}",
                        alternatives(expected)
                    )
                };
                return Err(Error::line(path, line_no, what));
            }
            if header {
                names = Some(fields.iter().map(|s| s.to_string()).collect::<Vec<_>>());
                continue;
            }
        }
        if fields.len() != channels {
            return Err(Error::line(
                path,
                line_no,
                format!("expected {channels} values, found {}", fields.len()),
            ));
        }
        let frame = values.len() / channels.max(1);
        for (c, f) in fields.iter().enumerate() {
            // A gap: what numpy and pandas write for a missing value (and
            // `format_frames` for a masked frame).
            if f.is_empty() || f.eq_ignore_ascii_case("nan") {
                if gaps.last().is_none_or(|g: &Gap| g.frame != frame) {
                    gaps.push(Gap {
                        frame,
                        line: line_no,
                        column: c + 1,
                    });
                }
                values.push(f64::NAN);
                continue;
            }
            let v: f64 = f.parse().map_err(|_| {
                Error::line(
                    path,
                    line_no,
                    format!("column {}: {} is not a number", c + 1, quoted(f)),
                )
            })?;
            if !v.is_finite() {
                return Err(Error::line(
                    path,
                    line_no,
                    format!("column {}: {} is not a finite number", c + 1, quoted(f)),
                ));
            }
            values.push(v);
        }
    }
    if values.is_empty() {
        return Err(Error::file(
            path,
            "no frames (the file has no numeric rows)",
        ));
    }
    Ok(Frames {
        channels,
        values,
        names,
        gaps,
    })
}

fn alternatives(v: &[usize]) -> String {
    let parts: Vec<String> = v.iter().map(|x| x.to_string()).collect();
    parts.join(" or ")
}

/// Reads a mask: one `0` (missing) or `1` (observed) a row (or a `.npy`
/// array of them).
pub fn read_mask(path: &Path) -> Result<Vec<bool>> {
    if crate::io::npy::is_npy(path) {
        return crate::io::npy::read_npy_mask(path);
    }
    parse_mask(&text(path)?, path)
}

/// [`read_mask`] of a file's text (`path` names it in errors).
pub fn parse_mask(text: &str, path: &Path) -> Result<Vec<bool>> {
    let mut mask = Vec::new();
    let mut first = true;
    for (k, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let was_first = first;
        first = false;
        // What numpy (`savetxt`: 0.000000000000000000e+00) and pandas
        // (True/False) write, as well as 0 and 1.
        let lower = line.to_ascii_lowercase();
        match (lower.as_str(), line.parse::<f64>()) {
            ("false", _) | (_, Ok(0.0)) => mask.push(false),
            ("true", _) | (_, Ok(1.0)) => mask.push(true),
            _ if was_first && !is_number(line) => {}
            _ => {
                return Err(Error::line(
                    path,
                    k + 1,
                    format!(
                        "expected 0 or false (missing), 1 or true (observed), found {}",
                        quoted(line)
                    ),
                ))
            }
        }
    }
    Ok(mask)
}

/// Writes frames to `path`: a `.npy` array if it ends so, else CSV (see
/// [`format_frames`]).
pub fn write_frames(
    path: &Path,
    names: Option<&[String]>,
    frames: &[f64],
    channels: usize,
    keep: Option<&[bool]>,
) -> Result<()> {
    if crate::io::npy::is_npy(path) {
        return crate::io::npy::write_npy_frames(path, frames, channels, keep);
    }
    crate::error::write_file(
        path,
        format_frames(names, frames, channels, keep).as_bytes(),
    )
}

/// Frames as CSV: a header of `names` (`ch0`, `ch1`, … if none), then one
/// frame a row; a row with `keep[t] == false` has empty fields (what
/// numpy's `genfromtxt` and pandas read as missing).
pub fn format_frames(
    names: Option<&[String]>,
    frames: &[f64],
    channels: usize,
    keep: Option<&[bool]>,
) -> String {
    let channels = channels.max(1);
    let header: Vec<String> = match names {
        Some(n) if n.len() == channels => n.to_vec(),
        _ => (0..channels).map(|c| format!("ch{c}")).collect(),
    };
    let mut s = header.join(",") + "\n";
    for (t, row) in frames.chunks_exact(channels).enumerate() {
        if keep.is_some_and(|k| !k.get(t).copied().unwrap_or(true)) {
            s += &",".repeat(channels - 1);
        } else {
            let fields: Vec<String> = row.iter().map(|v| format!("{v:.9e}")).collect();
            s += &fields.join(",");
        }
        s.push('\n');
    }
    s
}

/// One activation: `ŷ_t += strength · w_{primitive, t − onset}`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Activation {
    /// Primitive index.
    pub primitive: usize,
    /// Onset frame `s` (negative: the occurrence started before frame 0).
    pub onset: isize,
    /// Strength `a_p(s)`.
    pub strength: f64,
}

/// The activations CSV: a header and one nonzero activation a row.
pub fn format_activations(acts: &[Activation]) -> String {
    let mut s = String::from("primitive,onset,strength\n");
    for a in acts {
        let _ = writeln!(s, "{},{},{:e}", a.primitive, a.onset, a.strength);
    }
    s
}

/// Reads an activations CSV written by [`format_activations`].
pub fn read_activations(path: &Path) -> Result<Vec<Activation>> {
    parse_activations(&text(path)?, path)
}

/// [`read_activations`] of a file's text (`path` names it in errors).
pub fn parse_activations(text: &str, path: &Path) -> Result<Vec<Activation>> {
    let mut out = Vec::new();
    for (k, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || (k == 0 && line.starts_with("primitive")) {
            continue;
        }
        let f: Vec<&str> = line.split(',').map(str::trim).collect();
        let bad = || Error::line(path, k + 1, "expected primitive,onset,strength");
        if f.len() != 3 {
            return Err(bad());
        }
        out.push(Activation {
            primitive: f[0].parse().map_err(|_| bad())?,
            onset: f[1].parse().map_err(|_| bad())?,
            strength: f[2].parse().map_err(|_| bad())?,
        });
    }
    Ok(out)
}
