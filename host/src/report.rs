//! Training reports: SVG plots a person looks at, and an `index.html` that
//! shows them with the summary numbers. Plain SVG written by hand: line
//! plots with axes, tick labels and a legend, no dependencies.

use crate::error::{write_file, Error, Result};
use crate::infer::encode::encode;
use crate::io::dictionary::Dictionary;
use crate::learn::train::TrainReport;
use std::fmt::Write as _;
use std::path::Path;

const COLORS: [&str; 8] = [
    "#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#7f7f7f",
];

/// One line of a plot.
pub struct Series {
    /// Legend label.
    pub label: String,
    /// Points `(x, y)`.
    pub points: Vec<(f64, f64)>,
    /// Draw as vertical stems from 0 instead of a line.
    pub stems: bool,
    /// Draw dashed (told apart from a solid line in print, not by colour
    /// alone).
    pub dashed: bool,
    /// Draw each point as a dotted vertical line across the panel at its x
    /// (an event on the x axis; its y is ignored).
    pub rules: bool,
}

impl Series {
    /// A solid line.
    pub fn line(label: impl Into<String>, points: Vec<(f64, f64)>) -> Series {
        Series {
            label: label.into(),
            points,
            stems: false,
            dashed: false,
            rules: false,
        }
    }
}

/// Round tick positions over `lo ..= hi`: steps of 1, 2, 2.5 or 5 times a
/// power of ten (at least 1 when `integer`), about six of them; the axis range
/// widened to the outer ticks, and the decimals a label needs.
fn ticks(lo: f64, hi: f64, integer: bool) -> (f64, f64, Vec<f64>, usize) {
    let raw = ((hi - lo) / 6.0).max(f64::MIN_POSITIVE);
    let magnitude = 10f64.powf(raw.log10().floor());
    let mut step = [1.0, 2.0, 2.5, 5.0, 10.0]
        .iter()
        .map(|m| m * magnitude)
        .find(|&s| s >= raw * (1.0 - 1e-9))
        .unwrap_or(10.0 * magnitude);
    if integer {
        step = step.max(1.0).round();
    }
    // The outer ticks at or just beyond the data (a value on a tick, up to
    // rounding, is its own outer tick).
    let first = (lo / step + 1e-9).floor() * step;
    let last = (hi / step - 1e-9).ceil() * step;
    let count = ((last - first) / step).round() as usize;
    let at: Vec<f64> = (0..=count.min(20))
        .map(|k| first + k as f64 * step)
        .collect();
    // The fewest decimals that write the step exactly.
    let decimals = (0..12)
        .find(|&d| {
            let scaled = step * 10f64.powi(d as i32);
            (scaled - scaled.round()).abs() <= 1e-6 * scaled
        })
        .unwrap_or(12);
    (first, last, at, decimals)
}

/// A tick label: `decimals` places, or powers of ten for very large and
/// very small values (`2.5e-4`), never `-0`.
fn tick_label(v: f64, decimals: usize) -> String {
    // A tick at zero, up to rounding (and never "-0").
    let v = if (v * 10f64.powi(decimals.min(12) as i32)).abs() < 0.5 {
        0.0
    } else {
        v
    };
    if v != 0.0 && (v.abs() >= 1e5 || decimals > 4) {
        let text = format!("{v:.1e}");
        return text.replace(".0e", "e");
    }
    format!("{v:.decimals$}")
}

/// Axis labels of a panel.
pub struct Axes<'a> {
    /// Under the x axis.
    pub x: &'a str,
    /// Beside the y axis (with its unit).
    pub y: &'a str,
}

/// Draws one panel (axes, round ticks, labels, series and their legend) at
/// `(x, y)` of size `w × h` into `s`.
fn panel(
    s: &mut String,
    at: (f64, f64, f64, f64),
    title: &str,
    axes: &Axes<'_>,
    series: &[Series],
) {
    let (px, py, w, h) = at;
    let (l, r, t, b) = (px + 64.0, px + w - 150.0, py + 26.0, py + h - 42.0);
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(x, y) in series
        .iter()
        .filter(|s| !s.rules)
        .flat_map(|s| s.points.iter())
    {
        if x.is_finite() && y.is_finite() {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
    }
    if series.iter().any(|s| s.stems) {
        y0 = y0.min(0.0);
        y1 = y1.max(0.0);
    }
    if x0 > x1 {
        (x0, x1) = (0.0, 1.0);
    }
    if y0 > y1 {
        (y0, y1) = (0.0, 1.0);
    }
    if x1 - x0 <= 0.0 {
        x1 = x0 + 1.0;
    }
    if y1 - y0 <= 0.0 {
        (y0, y1) = (y0 - 0.5, y1 + 0.5);
    }
    let integer_x = series
        .iter()
        .flat_map(|s| s.points.iter())
        .all(|&(x, _)| x.fract() == 0.0);
    let (x0, x1, xt, xd) = ticks(x0, x1, integer_x);
    let (y0, y1, yt, yd) = ticks(y0, y1, false);
    let sx = |x: f64| l + (x - x0) / (x1 - x0) * (r - l);
    let sy = |y: f64| b - (y - y0) / (y1 - y0) * (b - t);
    let _ = write!(
        s,
        r#"<text x="{l}" y="{}" font-size="13" font-weight="bold">{}</text>"#,
        py + 16.0,
        escape(title)
    );
    for &y in &yt {
        let _ = write!(
            s,
            r##"<line x1="{l}" x2="{r}" y1="{0}" y2="{0}" stroke="#e4e4e4"/><text x="{1}" y="{2}" text-anchor="end">{3}</text>"##,
            sy(y),
            l - 5.0,
            sy(y) + 4.0,
            tick_label(y, yd)
        );
    }
    for &x in &xt {
        let _ = write!(
            s,
            r##"<line x1="{0}" x2="{0}" y1="{b}" y2="{1}" stroke="#444"/><text x="{0}" y="{2}" text-anchor="middle">{3}</text>"##,
            sx(x),
            b + 4.0,
            b + 17.0,
            tick_label(x, xd)
        );
    }
    let _ = write!(
        s,
        r##"<rect x="{l}" y="{t}" width="{}" height="{}" fill="none" stroke="#444"/>"##,
        r - l,
        b - t
    );
    let _ = write!(
        s,
        r#"<text x="{}" y="{}" text-anchor="middle">{}</text>"#,
        (l + r) / 2.0,
        b + 33.0,
        escape(axes.x)
    );
    let _ = write!(
        s,
        r#"<text transform="translate({},{}) rotate(-90)" text-anchor="middle">{}</text>"#,
        px + 14.0,
        (t + b) / 2.0,
        escape(axes.y)
    );
    for (i, ser) in series.iter().enumerate() {
        let color = COLORS[i % COLORS.len()];
        let dash = if ser.dashed {
            r#" stroke-dasharray="6 3""#
        } else {
            ""
        };
        if ser.rules {
            for &(x, _) in ser.points.iter().filter(|p| p.0 >= x0 && p.0 <= x1) {
                let _ = write!(
                    s,
                    r#"<line x1="{0}" x2="{0}" y1="{t}" y2="{b}" stroke="{color}" stroke-width="1.5" stroke-dasharray="2 3"/>"#,
                    sx(x)
                );
            }
        } else if ser.stems {
            for &(x, y) in ser
                .points
                .iter()
                .filter(|p| p.0.is_finite() && p.1.is_finite())
            {
                let _ = write!(
                    s,
                    r#"<line x1="{0}" x2="{0}" y1="{1}" y2="{2}" stroke="{color}" stroke-width="1.5"/>"#,
                    sx(x),
                    sy(0.0),
                    sy(y)
                );
            }
        } else {
            let path: Vec<String> = ser
                .points
                .iter()
                .filter(|p| p.0.is_finite() && p.1.is_finite())
                .map(|&(x, y)| format!("{:.1},{:.1}", sx(x), sy(y)))
                .collect();
            let _ = write!(
                s,
                r#"<polyline fill="none" stroke="{color}" stroke-width="1.5"{dash} points="{}"/>"#,
                path.join(" ")
            );
        }
        let ly = t + 10.0 + 16.0 * i as f64;
        if ly > b {
            continue;
        }
        let dash = if ser.rules {
            r#" stroke-dasharray="2 3""#
        } else {
            dash
        };
        let _ = write!(
            s,
            r#"<line x1="{0}" x2="{1}" y1="{ly}" y2="{ly}" stroke="{color}" stroke-width="2.5"{dash}/><text x="{2}" y="{3}">{4}</text>"#,
            r + 10.0,
            r + 34.0,
            r + 40.0,
            ly + 4.0,
            escape(&ser.label)
        );
    }
}

fn escape(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

const PANEL: (f64, f64) = (720.0, 260.0);

/// An SVG line plot: round ticks, both axes labelled, a legend that shows
/// each line's colour and style.
pub fn plot(title: &str, axes: &Axes<'_>, series: &[Series]) -> String {
    small_multiples(&[(title.to_string(), series)], axes)
}

/// Several panels of the same axes, one under the other, in one SVG.
pub fn small_multiples(panels: &[(String, &[Series])], axes: &Axes<'_>) -> String {
    let (w, h) = PANEL;
    let height = h * panels.len().max(1) as f64;
    let mut s = format!(
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{height}" font-family="sans-serif" font-size="12"><rect width="{w}" height="{height}" fill="white"/>"#
    );
    for (k, (title, series)) in panels.iter().enumerate() {
        panel(&mut s, (0.0, h * k as f64, w, h), title, axes, series);
    }
    s.push_str("</svg>\n");
    s
}

/// The sequence a report shows, encoded with the dictionary.
pub struct View<'a> {
    /// What it is ("training sequence 1", "held-out 35_02").
    pub name: String,
    /// Its frames, in the dictionary's channels.
    pub frames: &'a [f64],
    /// Its activations (the layout of `Primitives::activation_index`).
    pub activations: &'a [f64],
    /// Its objective ½ Σ_t ||y_t − ŷ_t||², as `encode` prints it.
    pub objective: f64,
    /// The coverage bound it was encoded with.
    pub delta: f64,
}

/// Writes the training report into `dir`: `primitives.svg`,
/// `activations.svg`, `reconstruction.svg`, `objective.svg`, `index.html`.
/// Every channel is drawn (one panel a primitive and a channel), data
/// solid and reconstruction dashed, axes in frames (seconds when `rate` is
/// known) and in the dictionary's units.
pub fn write_report(
    dir: &Path,
    dict: &Dictionary,
    report: &TrainReport,
    view: &View<'_>,
    rate: Option<f64>,
) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::file(dir, format!("cannot create: {e}")))?;
    let d = dict.channels;
    let prims = dict.primitives();
    let (frames, activations) = (view.frames, view.activations);
    let units = if dict.preprocessing.is_some() {
        "value (PCA units)"
    } else {
        "value (data units)"
    };
    let names: Vec<String> = (0..d)
        .map(|c| match (&dict.channel_names, &dict.preprocessing) {
            (Some(n), _) if n.len() == d => n[c].clone(),
            (_, Some(_)) => format!("PC{}", c + 1),
            _ => format!("channel {c}"),
        })
        .collect();
    let (time, time_label) = match rate {
        Some(r) => (1.0 / r, "time (s)"),
        None => (1.0, "frame"),
    };
    // Primitives: a panel each, every channel.
    let mut panels = Vec::new();
    for p in 0..prims.count() {
        let series: Vec<Series> = (0..d)
            .map(|c| {
                Series::line(
                    names[c].clone(),
                    (0..prims.length(p))
                        .map(|q| (q as f64 * time, prims.column(p, q)[c]))
                        .collect(),
                )
            })
            .collect();
        panels.push((
            format!("Primitive {p} ({} frames)", prims.length(p)),
            series,
        ));
    }
    let panels: Vec<(String, &[Series])> =
        panels.iter().map(|(t, s)| (t.clone(), &s[..])).collect();
    write_file(
        &dir.join("primitives.svg"),
        small_multiples(
            &panels,
            &Axes {
                x: if rate.is_some() {
                    "time into the primitive (s)"
                } else {
                    "frame of the primitive"
                },
                y: units,
            },
        )
        .as_bytes(),
    )?;
    // Activations: strength per onset, stems, a colour a primitive.
    let l = frames.len() / d;
    let mut series = Vec::new();
    let mut k = 0;
    for p in 0..prims.count() {
        let first = prims.first_onset(p);
        let mut pts = Vec::new();
        for j in 0..prims.onsets(p, l) {
            if activations[k] != 0.0 {
                pts.push(((first + j as isize) as f64 * time, activations[k]));
            }
            k += 1;
        }
        series.push(Series {
            stems: true,
            ..Series::line(format!("primitive {p}"), pts)
        });
    }
    write_file(
        &dir.join("activations.svg"),
        plot(
            &format!("Activations on {}", view.name),
            &Axes {
                x: if rate.is_some() {
                    "onset (s)"
                } else {
                    "onset frame"
                },
                y: "strength a_p(s)",
            },
            &series,
        )
        .as_bytes(),
    )?;
    // Data against reconstruction: a panel a channel.
    let mut yhat = vec![0.0; frames.len()];
    prims.reconstruct(activations, &mut yhat);
    let panels: Vec<(String, Vec<Series>)> = (0..d)
        .map(|c| {
            let data = Series::line(
                "data",
                (0..l)
                    .map(|t| (t as f64 * time, frames[t * d + c]))
                    .collect(),
            );
            let recon = Series {
                dashed: true,
                ..Series::line(
                    "reconstruction",
                    (0..l).map(|t| (t as f64 * time, yhat[t * d + c])).collect(),
                )
            };
            (format!("{}: {}", view.name, names[c]), vec![data, recon])
        })
        .collect();
    let panels: Vec<(String, &[Series])> =
        panels.iter().map(|(t, s)| (t.clone(), &s[..])).collect();
    write_file(
        &dir.join("reconstruction.svg"),
        small_multiples(
            &panels,
            &Axes {
                x: time_label,
                y: units,
            },
        )
        .as_bytes(),
    )?;
    // A removal changes the problem, so the objective may jump there: the
    // removals are drawn where they happened.
    let mut series = vec![Series::line(
        "objective",
        report
            .objective
            .iter()
            .enumerate()
            .map(|(i, &f)| ((i + 1) as f64, f))
            .collect(),
    )];
    if !report.selections.is_empty() {
        series.push(Series {
            rules: true,
            ..Series::line(
                "primitive removed",
                report
                    .selections
                    .iter()
                    .map(|sel| ((sel.iteration + 1) as f64, 0.0))
                    .collect(),
            )
        });
    }
    write_file(
        &dir.join("objective.svg"),
        plot(
            "Training objective per iteration",
            &Axes {
                x: "iteration",
                y: "objective (data scaled to unit RMS)",
            },
            &series,
        )
        .as_bytes(),
    )?;
    let seconds = |q: usize| rate.map_or(String::new(), |r| format!(" ({:.2} s)", q as f64 / r));
    let lengths: Vec<String> = report
        .lengths
        .iter()
        .map(|&q| format!("{q} frames{}", seconds(q)))
        .collect();
    let nonzero = activations.iter().filter(|&&a| a != 0.0).count();
    let html = format!(
        "<!doctype html><html><head><meta charset=\"utf-8\"><title>stprim training report</title></head>\
         <body style=\"font-family:sans-serif;max-width:760px;margin:auto\"><h1>stprim training report</h1>\
         <p>{} primitive(s) kept: {}{}. {} iterations ({}), training objective {:.6e} → {:.6e}, {:.2} s. Data RMS {:.4}.</p>\
         <p>Shown below: {}, {l} frames, encoded at δ = {}: {nonzero} nonzero activations, objective ½ Σ ‖y − ŷ‖² = {:.4e}.</p>\
         <h2>Primitives</h2><img src=\"primitives.svg\"><h2>Activations</h2><img src=\"activations.svg\">\
         <h2>Data (solid) and reconstruction (dashed)</h2><img src=\"reconstruction.svg\"><h2>Objective</h2><img src=\"objective.svg\">\
         </body></html>\n",
        report.kept,
        lengths.join(", "),
        match report.selections.len() {
            0 => String::new(),
            n => format!("; {n} removed by selection (dotted in the objective plot)"),
        },
        report.objective.len(),
        report.stop.name(),
        report.objective.first().copied().unwrap_or(0.0),
        report.objective.last().copied().unwrap_or(0.0),
        report.seconds,
        report.scale,
        escape(&view.name),
        view.delta,
        view.objective,
    );
    write_file(&dir.join("index.html"), html.as_bytes())
}

/// The report of a training run on `frames`, `name`d (the first training
/// sequence, or a held-out one), encoded with the final dictionary at
/// `delta`.
pub fn write_training_report(
    dir: &Path,
    dict: &Dictionary,
    report: &crate::learn::train::TrainReport,
    name: &str,
    frames: &[f64],
    delta: f64,
    mocap: bool,
) -> Result<()> {
    let enc = encode(dict, frames, None, delta)?;
    write_report(
        dir,
        dict,
        report,
        &View {
            name: name.to_string(),
            frames,
            activations: &enc.activations,
            objective: enc.certificate.objective,
            delta,
        },
        mocap.then_some(crate::io::mocap::CMU_RATE),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_and_cover_the_data() {
        let (lo, hi, at, decimals) = ticks(0.0, 1.108, false);
        assert!(
            lo == 0.0 && (hi - 1.2).abs() < 1e-12 && decimals == 1,
            "{lo} {hi} {decimals}"
        );
        assert_eq!(at.len(), 7);
        let (lo, hi, at, _) = ticks(-70.3, 75.0, false);
        assert!(
            (lo + 75.0).abs() < 1e-9 && (hi - 75.0).abs() < 1e-9,
            "{lo} {hi}"
        );
        assert!(
            at.iter()
                .all(|t| ((t / 25.0).round() - t / 25.0).abs() < 1e-9),
            "{at:?}"
        );
        let (_, _, at, decimals) = ticks(0.0, 1.4, false);
        assert_eq!(decimals, 2, "{at:?}");
        // Iterations: whole numbers only.
        let (_, _, at, decimals) = ticks(1.0, 3.0, true);
        assert_eq!(decimals, 0);
        assert!(at.iter().all(|t| (t.round() - t).abs() < 1e-9), "{at:?}");
        assert_eq!(tick_label(-0.0000000001, 2), "0.00");
        assert_eq!(tick_label(2.5e-6, 7), "2.5e-6");
        assert_eq!(tick_label(150000.0, 0), "1.5e5");
        assert_eq!(tick_label(33.25, 0), "33");
    }

    #[test]
    fn a_report_draws_every_channel_labels_both_axes_and_dashes_the_reconstruction() {
        let dir = std::env::temp_dir().join(format!("stprim-report-{}", std::process::id()));
        let frames = [
            vec![vec![1.0, 0.0, -1.0], vec![0.5, 0.5, 0.0]],
            vec![vec![0.0, 2.0, 0.0]],
        ];
        let mut dict = Dictionary::from_frames(3, &frames);
        dict.channel_names = Some(vec!["hip".into(), "knee".into(), "ankle".into()]);
        let y: Vec<f64> = (0..60).map(|k| ((k * 7) % 5) as f64 * 0.3).collect();
        let enc = encode(&dict, &y, None, 1.3).unwrap();
        let report = TrainReport {
            stop: crate::learn::train::Stop::Converged,
            alternations: 3,
            objective: vec![3.0, 2.0, 1.5],
            kept: 2,
            lengths: vec![2, 1],
            selections: vec![crate::learn::train::Selection {
                iteration: 1,
                before: 2.5,
                after: 2.0,
                short: false,
            }],
            left_out: 0,
            restarts: Vec::new(),
            scale: 1.0,
            seconds: 0.1,
            wstep_gap: 0.0,
        };
        let view = View {
            name: "held-out walk".into(),
            frames: &y,
            activations: &enc.activations,
            objective: enc.certificate.objective,
            delta: 1.3,
        };
        write_report(&dir, &dict, &report, &view, None).unwrap();
        let svg = std::fs::read_to_string(dir.join("reconstruction.svg")).unwrap();
        for name in ["hip", "knee", "ankle"] {
            assert!(
                svg.contains(&format!("held-out walk: {name}")),
                "a panel for {name}"
            );
        }
        assert_eq!(
            svg.matches("stroke-dasharray").count(),
            6,
            "reconstructions and their legend dashed"
        );
        assert_eq!(svg.matches("rotate(-90)").count(), 3, "a y label a panel");
        assert!(svg.contains("value (data units)"));
        let html = std::fs::read_to_string(dir.join("index.html")).unwrap();
        assert!(
            html.contains("held-out walk") && html.contains(&format!("{:.4e}", view.objective))
        );
        let objective = std::fs::read_to_string(dir.join("objective.svg")).unwrap();
        // Iterations 1..3: whole-number ticks only.
        assert!(!objective.contains(">1.5<") && objective.contains(">iteration<"));
        // The removal drawn where it happened (iteration 2), dotted, in the
        // legend.
        assert!(objective.contains(">primitive removed<"));
        assert_eq!(objective.matches("stroke-dasharray=\"2 3\"").count(), 2);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
