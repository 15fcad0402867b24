//! `stprim export` and `stprim inspect`: a dictionary's device blob, and
//! what a dictionary file holds.

use super::say;
use crate::error::{read_file, write_file, Error, Result};
use crate::io::dictionary::Dictionary;
use serde_json::json;
use std::io::Write;
use std::path::{Path, PathBuf};
use stprim_core::blob::{self, BlobView};

/// Options of `stprim export`.
#[derive(Debug, clap::Args)]
pub(super) struct ExportArgs {
    /// Dictionary (JSON).
    #[arg(long, value_name = "D.json")]
    pub dict: PathBuf,
    /// Output blob.
    #[arg(long, value_name = "D.bin")]
    pub out: PathBuf,
    /// Leave the stored PCA out: the device then takes frames in the
    /// dictionary's channels (`stprim replay --dict D.json` projects
    /// them on the host), and needs no room for the projection.
    #[arg(long)]
    pub no_preprocessing: bool,
}

/// Options of `stprim inspect`.
#[derive(Debug, clap::Args)]
pub(super) struct InspectArgs {
    /// The dictionary file.
    pub path: PathBuf,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

pub(super) fn export(a: ExportArgs, out: &mut dyn Write) -> Result<()> {
    let ExportArgs {
        dict,
        out: path,
        no_preprocessing,
    } = a;
    let mut d = Dictionary::load(&dict)?;
    if d.lengths.is_empty() {
        return Err(Error::file(
            &dict,
            "has no primitives: nothing to export (a device and `stream` need at least one)",
        ));
    }
    if no_preprocessing {
        d.preprocessing = None;
    }
    let bytes = d.to_blob().map_err(|e| Error::file(&dict, e))?;
    write_file(&path, &bytes)?;
    let crc = BlobView::parse(&bytes).map(|b| b.crc()).unwrap_or(0);
    say(
        out,
        format!(
            "wrote {} ({} bytes, CRC-32 {crc:#010x})",
            path.display(),
            bytes.len()
        ),
    )
}

pub(super) fn inspect(a: &InspectArgs, out: &mut dyn Write) -> Result<()> {
    show(&a.path, a.json, out)
}

fn show(path: &Path, json: bool, out: &mut dyn Write) -> Result<()> {
    let bytes = read_file(path)?;
    let is_blob = bytes.starts_with(&blob::MAGIC);
    let (dict, blob_bytes) = if is_blob {
        let d = Dictionary::from_blob(&bytes).map_err(|e| Error::file(path, e))?;
        (d, bytes.clone())
    } else {
        // Not a blob: JSON, or an error that says what the file is not.
        let d = Dictionary::from_bytes(&bytes, path)?;
        let b = d.to_blob().map_err(|e| Error::file(path, e))?;
        (d, b)
    };
    let view = BlobView::parse(&blob_bytes).map_err(|e| Error::file(path, e))?;
    let frames: usize = dict.lengths.iter().sum();
    let raw = dict.preprocessing.as_ref().map_or(0, |p| p.raw_channels());
    if json {
        let v = json!({
            "path": path.display().to_string(),
            "kind": if is_blob { "blob" } else { "json" },
            "file_bytes": bytes.len(),
            "blob_bytes": blob_bytes.len(),
            "blob_version": blob::VERSION,
            "crc32": format!("{:#010x}", view.crc()),
            "channels": dict.channels,
            "primitives": dict.lengths.len(),
            "lengths": dict.lengths,
            "weights": frames * dict.channels,
            "raw_channels": raw,
            "delta": dict.delta,
            "scale": dict.scale,
            "usable": !dict.lengths.is_empty(),
        });
        return say(out, v.to_string());
    }
    let mut s = if is_blob {
        format!(
            "{}: stprim dictionary blob v{}, {} bytes, CRC-32 {:#010x} (valid)\n",
            path.display(),
            blob::VERSION,
            bytes.len(),
            view.crc()
        )
    } else {
        format!(
            "{}: stprim dictionary JSON, {} bytes; its blob: {} bytes, CRC-32 {:#010x}\n",
            path.display(),
            bytes.len(),
            blob_bytes.len(),
            view.crc()
        )
    };
    s += &format!(
        "channels {}, primitives {}, lengths {:?} ({frames} frames, {} weights)\n",
        dict.channels,
        dict.lengths.len(),
        dict.lengths,
        frames * dict.channels
    );
    s += &match &dict.preprocessing {
        Some(_) => format!(
            "preprocessing: {raw} raw channels → {} (mean and basis)\n",
            dict.channels
        ),
        None => "preprocessing: none (frames are encoded as given)\n".into(),
    };
    // Values as a user wrote them: a blob keeps `f32`, whose shortest
    // decimal is what was stored (1.3, not 1.2999999523162842).
    let value = |v: f64| (v as f32).to_string();
    s += &format!(
        "delta {}, data scale (RMS of the training data) {}",
        dict.delta
            .map_or("not stored (1.3 when encoding)".into(), value),
        match dict.scale {
            None => "not stored".into(),
            // A blob has no "unknown": it stores 1 then.
            Some(v) if is_blob && v == 1.0 => "1 (a blob's value when it is not known)".into(),
            Some(v) => value(v),
        }
    );
    if dict.lengths.is_empty() {
        s += "\nno primitives: well-formed, but encode, stream and a device refuse it";
    }
    say(out, s)
}
