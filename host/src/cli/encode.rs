//! `stprim encode`: the exact batch solve of a sequence against a
//! dictionary (or the dictionary's own method for a baseline).

use super::{say, Sources};
use crate::error::{write_file, Error, Result};
use crate::infer::encode::encode_with;
use crate::infer::encode::reconstruction_in;
use crate::io::csv::{format_activations, read_mask, write_frames, Activation, Frames};
use crate::io::dictionary::{Dictionary, DEFAULT_DELTA};
use crate::io::input::{in_dictionary_space, read_input};
use serde_json::json;
use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;
use stprim_core::solver::Settings;

#[derive(Debug, clap::Args)]
pub(super) struct Args {
    #[command(flatten)]
    pub sources: Sources,
    /// One value a frame: 0 or false (missing), 1 or true (observed), as
    /// CSV rows or a `.npy` array. Frames with a NaN or an empty value are
    /// missing without it.
    #[arg(long, value_name = "M.csv")]
    pub mask: Option<PathBuf>,
    /// Coverage bound δ [default: the dictionary's, else 1.3].
    #[arg(long)]
    pub delta: Option<f64>,
    /// Relative gap the solve certifies: the objective is at most this
    /// share above the optimum (plus 1e-14 of the data's energy, the
    /// rounding level of an exact fit). Looser is faster. A baseline's
    /// dictionary (`mp`, `sc`) is encoded by its own method, which has its
    /// own stopping rule.
    #[arg(long, default_value_t = 1e-8, value_name = "REL")]
    pub tolerance: f64,
    /// Write the nonzero activations as CSV `primitive,onset,strength`.
    #[arg(long, value_name = "A.csv")]
    pub out: Option<PathBuf>,
    /// Write the reconstruction ŷ as CSV (a `.npy` array if the name ends
    /// so), one frame a row, in the input's
    /// channels (the raw ones, through the stored PCA, when the input is
    /// raw); masked frames too (the model's fill-in).
    #[arg(long, value_name = "R.csv")]
    pub reconstruction: Option<PathBuf>,
    /// Write the residual y − ŷ as CSV (or `.npy`), in the input's
    /// channels; masked frames have empty fields (NaN in `.npy`).
    #[arg(long, value_name = "E.csv")]
    pub residual: Option<PathBuf>,
    /// Write the occurrences as CSV `primitive,onset,strength,observed,first,last`:
    /// each primitive's activations grouped as the stream groups them into
    /// events (the activations within a tenth of its length of each peak of
    /// their mass; onset strength-weighted), those of total strength ≥
    /// --threshold.
    #[arg(long, value_name = "O.csv")]
    pub occurrences: Option<PathBuf>,
    /// Least total strength of an occurrence.
    #[arg(long, default_value_t = 0.5)]
    pub threshold: f32,
    /// Least share of an occurrence's support in observed frames (inside
    /// the sequence and not masked), as for `stream`.
    #[arg(long, default_value_t = 0.5)]
    pub min_observed: f32,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

pub(super) fn run(a: Args, out: &mut dyn Write, err: &mut dyn Write) -> Result<()> {
    let (dict_path, input, mask_path, delta, out_path, json) = (
        a.sources.dict.as_path(),
        a.sources.input.as_path(),
        a.mask.as_deref(),
        a.delta,
        a.out.as_deref(),
        a.json,
    );
    let dict = Dictionary::load(dict_path)?;
    let d = dict.channels;
    let mut accepted = vec![d];
    if let Some(pre) = &dict.preprocessing {
        accepted.push(pre.raw_channels());
    }
    let mut frames = read_input(input, &accepted)?;
    let mask = match mask_path {
        Some(p) => frames.observed(input, Some((read_mask(p)?, p)))?,
        None => frames.observed(input, None)?,
    };
    let values = in_dictionary_space(&dict, &frames);
    let l = values.len() / d;
    let delta = delta.or(dict.delta).unwrap_or(DEFAULT_DELTA);
    if !(delta.is_finite() && delta >= 0.0) {
        return Err(Error::new(format!(
            "--delta {delta}: expected a finite number ≥ 0"
        )));
    }
    if !(a.tolerance.is_finite() && a.tolerance > 0.0 && a.tolerance < 1.0) {
        return Err(Error::new(format!(
            "--tolerance {}: expected a relative gap between 0 and 1 (exclusive)",
            a.tolerance
        )));
    }
    let method = crate::baselines::Method::of(&dict);
    if method != crate::baselines::Method::Ours {
        let start = Instant::now();
        let (acts, objective) =
            crate::baselines::encode_with_method(&dict, &values, mask.as_deref(), method)?;
        if let Some(p) = out_path {
            write_file(p, format_activations(&acts).as_bytes())?;
        }
        write_fit(&a, &dict, &frames, &acts, mask.as_deref())?;
        let found = occurrences_of(&a, &dict, &acts, l, mask.as_deref())?;
        let seconds = start.elapsed().as_secs_f64();
        return if json {
            say(
                out,
                json!({"method": method.name(), "objective": objective, "frames": l,
                    "channels": d, "primitives": dict.lengths.len(), "active": acts.len(),
                    "occurrences": found.len(), "seconds": seconds})
                .to_string(),
            )
        } else {
            say(
                out,
                format!(
                    "encoded {l} frames with {} ({} activations, {} occurrences of strength ≥ {}): objective {objective:.6e}",
                    method.name(),
                    acts.len(),
                    found.len(),
                    a.threshold
                ),
            )
        };
    }
    let settings = Settings {
        tolerance: a.tolerance,
        ..Settings::default()
    };
    let start = Instant::now();
    let enc = encode_with(&dict, &values, mask.as_deref(), delta, &settings)
        .map_err(|e| Error::file(input, e))?;
    let seconds = start.elapsed().as_secs_f64();
    let cert = enc.certificate;
    let acts = enc.nonzero(&dict);
    if let Some(p) = out_path {
        write_file(p, format_activations(&acts).as_bytes())?;
    }
    write_fit(&a, &dict, &frames, &acts, mask.as_deref())?;
    let found = occurrences_of(&a, &dict, &acts, l, mask.as_deref())?;
    let outcome = format!("{:?}", cert.outcome);
    if !matches!(cert.outcome, stprim_core::solver::Outcome::Converged) {
        let _ = writeln!(
            err,
            "warning: the solver stopped with outcome {outcome}; the certified gap is {:.3e}",
            cert.gap
        );
    }
    if json {
        let v = json!({
            "objective": cert.objective,
            "gap": cert.gap,
            "iterations": cert.iterations,
            "outcome": outcome,
            "frames": l,
            "channels": d,
            "primitives": dict.lengths.len(),
            "delta": delta,
            "active": cert.active,
            "max_violation": cert.max_violation,
            "masked_frames": mask.as_ref().map_or(0, |m| m.iter().filter(|&&x| !x).count()),
            "occurrences": found.iter().map(|e| json!({
                "primitive": e.primitive,
                "onset": crate::cli::round_onset(e.onset()),
                "strength": f64::from(e.strength),
                "observed": f64::from(e.observed),
            })).collect::<Vec<_>>(),
            "seconds": seconds,
        });
        say(out, v.to_string())
    } else {
        say(
            out,
            format!(
                "encoded {l} frames of {d} channels against {} primitives (δ = {delta})\n\
                 objective {:.6e}, certified gap {:.2e} ({} interior-point iterations, {outcome})\n\
                 {} nonzero activations{}, {} occurrences of strength ≥ {}; {:.3} s",
                dict.lengths.len(),
                cert.objective,
                cert.gap,
                cert.iterations,
                cert.active,
                out_path.map_or(String::new(), |p| format!(", written to {}", p.display())),
                found.len(),
                a.threshold,
                seconds
            ),
        )
    }
}

/// `--reconstruction` and `--residual`, in the input's channels.
fn write_fit(
    a: &Args,
    dict: &Dictionary,
    frames: &Frames,
    acts: &[Activation],
    mask: Option<&[bool]>,
) -> Result<()> {
    if a.reconstruction.is_none() && a.residual.is_none() {
        return Ok(());
    }
    let yhat = reconstruction_in(dict, frames, acts);
    let names = frames.names.as_deref();
    if let Some(p) = &a.reconstruction {
        write_frames(p, names, &yhat, frames.channels, None)?;
    }
    if let Some(p) = &a.residual {
        let residual: Vec<f64> = frames
            .values
            .iter()
            .zip(&yhat)
            .map(|(y, f)| y - f)
            .collect();
        write_frames(p, names, &residual, frames.channels, mask)?;
    }
    Ok(())
}

/// The occurrences of the activations (as a stream's events), written to
/// `--occurrences` if asked.
fn occurrences_of(
    a: &Args,
    dict: &Dictionary,
    acts: &[Activation],
    frames: usize,
    mask: Option<&[bool]>,
) -> Result<Vec<stprim_core::stream::Event>> {
    let found = crate::infer::encode::events(dict, acts, frames, mask, a.threshold, a.min_observed);
    if let Some(p) = &a.occurrences {
        let mut csv = String::from("primitive,onset,strength,observed,first,last\n");
        for e in &found {
            csv += &format!(
                "{},{},{},{},{},{}\n",
                e.primitive,
                crate::cli::round_onset(e.onset()),
                e.strength,
                e.observed,
                e.first,
                e.last
            );
        }
        write_file(p, csv.as_bytes())?;
    }
    Ok(found)
}
