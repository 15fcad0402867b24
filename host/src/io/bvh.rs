//! BVH motion files: the channels of the hierarchy, in file order, and the
//! frames of the MOTION section.
//!
//! ```text
//! HIERARCHY
//! ROOT Hips { OFFSET 0 0 0  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
//!   JOINT Spine { OFFSET …  CHANNELS 3 Zrotation Xrotation Yrotation … End Site { OFFSET … } } }
//! MOTION
//! Frames: 2
//! Frame Time: 0.008333
//! v v v …   (one line per frame, one value per channel)
//! ```
//!
//! Errors name the file and line: a malformed `CHANNELS`, unbalanced braces,
//! a missing `Frames:`/`Frame Time:`, a frame with too few or too many
//! values, a non-number, fewer frames than declared.

use crate::error::{quoted, read_file, Error, Result};
use crate::io::mocap::Motion;
use std::path::Path;

/// Reads a BVH file.
pub fn read_bvh(path: &Path) -> Result<Motion> {
    let bytes = read_file(path)?;
    let text = String::from_utf8(bytes).map_err(|e| {
        Error::file(
            path,
            format!(
                "not text (invalid UTF-8 at byte {})",
                e.utf8_error().valid_up_to()
            ),
        )
    })?;
    parse_bvh(&text, path)
}

/// Parses a BVH text; `path` names the source in errors.
pub fn parse_bvh(text: &str, path: &Path) -> Result<Motion> {
    let mut lines = text.lines().enumerate().map(|(k, l)| (k + 1, l.trim()));
    let mut channels: Vec<String> = Vec::new();
    let mut joints: Vec<String> = Vec::new();
    let mut depth = 0i64;
    let mut seen_root = false;
    let mut header_ok = false;
    let mut motion_line = 0;
    for (line_no, line) in lines.by_ref() {
        if line.is_empty() {
            continue;
        }
        if !header_ok {
            if line != "HIERARCHY" {
                return Err(Error::line(
                    path,
                    line_no,
                    format!("expected HIERARCHY, found {}: not a BVH file", quoted(line)),
                ));
            }
            header_ok = true;
            continue;
        }
        let mut words = line.split_whitespace();
        let key = words.next().unwrap_or("");
        match key {
            "ROOT" | "JOINT" => {
                if key == "ROOT" {
                    seen_root = true;
                }
                let name = words
                    .next()
                    .ok_or_else(|| Error::line(path, line_no, format!("{key} without a name")))?;
                joints.push(name.to_string());
            }
            "End" => joints.push(String::new()),
            "{" => depth += 1,
            "}" => {
                depth -= 1;
                if depth < 0 {
                    return Err(Error::line(path, line_no, "unbalanced `}`"));
                }
            }
            "OFFSET" => {}
            "CHANNELS" => {
                let n: usize = words
                    .next()
                    .and_then(|w| w.parse().ok())
                    .ok_or_else(|| Error::line(path, line_no, "CHANNELS needs a count"))?;
                let names: Vec<&str> = words.collect();
                if names.len() != n {
                    return Err(Error::line(
                        path,
                        line_no,
                        format!("CHANNELS {n} lists {} names", names.len()),
                    ));
                }
                let joint = joints.last().cloned().unwrap_or_default();
                channels.extend(names.iter().map(|c| format!("{joint}.{c}")));
            }
            "MOTION" => {
                motion_line = line_no;
                break;
            }
            other => {
                return Err(Error::line(
                    path,
                    line_no,
                    format!("unexpected {other:?} in the hierarchy"),
                ))
            }
        }
    }
    if !seen_root || motion_line == 0 {
        return Err(Error::file(
            path,
            "truncated: no ROOT joint or no MOTION section",
        ));
    }
    if depth != 0 {
        return Err(Error::line(
            path,
            motion_line,
            "unbalanced braces in the hierarchy",
        ));
    }
    let mut header = |want: &str| -> Result<(usize, String)> {
        for (line_no, line) in lines.by_ref() {
            if line.is_empty() {
                continue;
            }
            return match line.strip_prefix(want) {
                Some(rest) => Ok((line_no, rest.trim().to_string())),
                None => Err(Error::line(
                    path,
                    line_no,
                    format!("expected {want:?}, found {}", quoted(line)),
                )),
            };
        }
        Err(Error::file(path, format!("truncated: no {want:?} line")))
    };
    let (fl, frames) = header("Frames:")?;
    let frames: usize = frames.parse().map_err(|_| {
        Error::line(
            path,
            fl,
            format!("Frames: {} is not a count", quoted(&frames)),
        )
    })?;
    let (tl, time) = header("Frame Time:")?;
    let time: f64 = time.parse().map_err(|_| {
        Error::line(
            path,
            tl,
            format!("Frame Time: {} is not a number", quoted(&time)),
        )
    })?;
    if !(time > 0.0 && time.is_finite()) {
        return Err(Error::line(path, tl, "Frame Time must be positive"));
    }
    let m = channels.len();
    // The declared count only hints the size: a frame takes at least two
    // bytes a value in the file, so no more is reserved than the file holds.
    let fits = text.len() / (2 * m.max(1));
    let mut values = Vec::with_capacity(frames.min(fits).saturating_mul(m));
    let mut count = 0;
    for (line_no, line) in lines {
        if line.is_empty() {
            continue;
        }
        let fields: Vec<&str> = line.split_whitespace().collect();
        if fields.len() != m {
            return Err(Error::line(
                path,
                line_no,
                format!(
                    "expected {m} values (one per channel), found {}",
                    fields.len()
                ),
            ));
        }
        for (c, f) in fields.iter().enumerate() {
            let v: f64 = f.parse().map_err(|_| {
                Error::line(
                    path,
                    line_no,
                    format!("channel {}: {} is not a number", channels[c], quoted(f)),
                )
            })?;
            if !v.is_finite() {
                return Err(Error::line(
                    path,
                    line_no,
                    format!("channel {}: {} is not finite", channels[c], quoted(f)),
                ));
            }
            values.push(v);
        }
        count += 1;
    }
    if count != frames {
        return Err(Error::file(
            path,
            format!("declares {frames} frames but has {count} (truncated?)"),
        ));
    }
    Ok(Motion {
        channels,
        values,
        rate: 1.0 / time,
    })
}
