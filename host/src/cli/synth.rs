//! `stprim synth`: a synthetic sequence with known primitives and onsets.

use super::say;
use crate::error::{write_file, Error, Result};
use crate::io::csv::format_activations;
use crate::io::dictionary::DEFAULT_DELTA;
use crate::synth::{generate, SynthSpec};
use serde_json::json;
use std::io::Write;
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub(super) struct Args {
    /// Output directory (created if missing).
    #[arg(long, value_name = "DIR")]
    pub out_dir: PathBuf,
    /// Channels D.
    #[arg(long, default_value_t = 4)]
    pub channels: usize,
    /// Primitive lengths, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "40,60")]
    pub lengths: Vec<usize>,
    /// Frames L.
    #[arg(long, default_value_t = 600)]
    pub frames: usize,
    /// Noise standard deviation relative to the signal RMS.
    #[arg(long, default_value_t = 0.05)]
    pub noise: f64,
    /// Seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

pub(super) fn run(a: Args, out: &mut dyn Write) -> Result<()> {
    let Args {
        out_dir,
        channels,
        lengths,
        frames,
        noise,
        seed,
    } = a;
    if channels == 0 || lengths.is_empty() || lengths.contains(&0) || frames == 0 {
        return Err(Error::new(
            "synth: channels, lengths and frames must be ≥ 1",
        ));
    }
    let s = generate(&SynthSpec {
        channels,
        lengths,
        frames,
        noise,
        seed,
        ..Default::default()
    });
    std::fs::create_dir_all(&out_dir)
        .map_err(|e| Error::file(&out_dir, format!("cannot create: {e}")))?;
    let mut dict = s.dictionary.clone();
    dict.delta = Some(DEFAULT_DELTA);
    dict.training = Some(json!({"method": "synthetic ground truth", "seed": seed, "noise": noise}));
    write_file(&out_dir.join("dict.json"), dict.to_json().as_bytes())?;
    let mut csv = (0..channels)
        .map(|c| format!("ch{c}"))
        .collect::<Vec<_>>()
        .join(",")
        + "\n";
    for f in s.frames.chunks_exact(channels) {
        let row: Vec<String> = f.iter().map(|v| format!("{v:.6}")).collect();
        csv += &row.join(",");
        csv.push('\n');
    }
    write_file(&out_dir.join("frames.csv"), csv.as_bytes())?;
    write_file(
        &out_dir.join("truth.csv"),
        format_activations(&s.truth).as_bytes(),
    )?;
    say(
            out,
            format!(
                "wrote {dir}/dict.json, {dir}/frames.csv ({frames} frames), {dir}/truth.csv ({n} occurrences)",
                dir = out_dir.display(),
                n = s.truth.len()
            ),
        )
}
