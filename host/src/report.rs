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
}

fn nice(v: f64) -> String {
    if v == 0.0 {
        "0".into()
    } else if v.abs() >= 1e4 || v.abs() < 1e-2 {
        format!("{v:.2e}")
    } else {
        format!("{v:.3}")
    }
}

/// An SVG line plot.
pub fn plot(title: &str, xlabel: &str, series: &[Series]) -> String {
    let (w, h) = (720.0, 300.0);
    let (l, r, t, b) = (70.0, 150.0, 30.0, 45.0);
    let pts = series.iter().flat_map(|s| s.points.iter());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(x, y) in pts {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if series.iter().any(|s| s.stems) {
        y0 = y0.min(0.0);
        y1 = y1.max(0.0);
    }
    if x0 >= x1 || x0.is_nan() || x1.is_nan() {
        x1 = x0 + 1.0;
    }
    if y0 >= y1 || y0.is_nan() || y1.is_nan() {
        y1 = y0 + 1.0;
    }
    let sx = |x: f64| l + (x - x0) / (x1 - x0) * (w - l - r);
    let sy = |y: f64| h - b - (y - y0) / (y1 - y0) * (h - t - b);
    let mut s = String::new();
    let _ = write!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" font-family="sans-serif" font-size="12">"#
    );
    let _ = write!(s, r#"<rect width="{w}" height="{h}" fill="white"/>"#);
    let _ = write!(
        s,
        r#"<text x="{}" y="18" font-size="14" font-weight="bold">{title}</text>"#,
        l
    );
    // Axes and ticks.
    let _ = write!(
        s,
        r##"<rect x="{l}" y="{t}" width="{}" height="{}" fill="none" stroke="#444"/>"##,
        w - l - r,
        h - t - b
    );
    for k in 0..=4 {
        let fx = x0 + (x1 - x0) * k as f64 / 4.0;
        let fy = y0 + (y1 - y0) * k as f64 / 4.0;
        let _ = write!(
            s,
            r#"<text x="{}" y="{}" text-anchor="middle">{}</text>"#,
            sx(fx),
            h - b + 16.0,
            nice(fx)
        );
        let _ = write!(
            s,
            r#"<text x="{}" y="{}" text-anchor="end">{}</text>"#,
            l - 6.0,
            sy(fy) + 4.0,
            nice(fy)
        );
        let _ = write!(
            s,
            r##"<line x1="{l}" x2="{0}" y1="{1}" y2="{1}" stroke="#eee"/>"##,
            w - r,
            sy(fy)
        );
    }
    let _ = write!(
        s,
        r#"<text x="{}" y="{}" text-anchor="middle">{xlabel}</text>"#,
        (l + w - r) / 2.0,
        h - 8.0
    );
    for (i, ser) in series.iter().enumerate() {
        let color = COLORS[i % COLORS.len()];
        if ser.stems {
            for &(x, y) in &ser.points {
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
                .map(|&(x, y)| format!("{:.1},{:.1}", sx(x), sy(y)))
                .collect();
            let _ = write!(
                s,
                r#"<polyline fill="none" stroke="{color}" stroke-width="1.5" points="{}"/>"#,
                path.join(" ")
            );
        }
        let ly = t + 14.0 + 16.0 * i as f64;
        let _ = write!(
            s,
            r#"<line x1="{0}" x2="{1}" y1="{ly}" y2="{ly}" stroke="{color}" stroke-width="3"/>"#,
            w - r + 10.0,
            w - r + 30.0
        );
        let _ = write!(
            s,
            r#"<text x="{}" y="{}">{}</text>"#,
            w - r + 36.0,
            ly + 4.0,
            ser.label
        );
    }
    s.push_str("</svg>\n");
    s
}

/// Writes the training report into `dir`: `primitives.svg`,
/// `activations.svg`, `reconstruction.svg`, `objective.svg`, `index.html`.
pub fn write_report(
    dir: &Path,
    dict: &Dictionary,
    report: &TrainReport,
    frames: &[f64],
    activations: &[f64],
    rate: Option<f64>,
) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::file(dir, format!("cannot create: {e}")))?;
    let d = dict.channels;
    let prims = dict.primitives();
    // Primitives: each channel over its length, primitives side by side.
    let mut series = Vec::new();
    let mut offset = 0.0;
    for p in 0..prims.count() {
        for c in 0..d.min(4) {
            let pts = (0..prims.length(p))
                .map(|q| (offset + q as f64, prims.column(p, q)[c]))
                .collect();
            series.push(Series {
                label: format!("p{p} ch{c}"),
                points: pts,
                stems: false,
            });
        }
        offset += prims.length(p) as f64 + 5.0;
    }
    write_file(
        &dir.join("primitives.svg"),
        plot(
            "Primitives (channels over their frames)",
            "frame (primitives side by side)",
            &series,
        )
        .as_bytes(),
    )?;
    // Activations: strength per onset, one row of stems per primitive.
    let l = frames.len() / d;
    let mut series = Vec::new();
    let mut k = 0;
    for p in 0..prims.count() {
        let first = prims.first_onset(p);
        let mut pts = Vec::new();
        for j in 0..prims.onsets(p, l) {
            if activations[k] != 0.0 {
                pts.push(((first + j as isize) as f64, activations[k]));
            }
            k += 1;
        }
        series.push(Series {
            label: format!("primitive {p}"),
            points: pts,
            stems: true,
        });
    }
    write_file(
        &dir.join("activations.svg"),
        plot(
            "Activations a_p(s) on the first training sequence",
            "onset frame s",
            &series,
        )
        .as_bytes(),
    )?;
    // Data against reconstruction.
    let mut yhat = vec![0.0; frames.len()];
    prims.reconstruct(activations, &mut yhat);
    let mut series = Vec::new();
    for c in 0..d.min(2) {
        series.push(Series {
            label: format!("data ch{c}"),
            points: (0..l).map(|t| (t as f64, frames[t * d + c])).collect(),
            stems: false,
        });
        series.push(Series {
            label: format!("recon ch{c}"),
            points: (0..l).map(|t| (t as f64, yhat[t * d + c])).collect(),
            stems: false,
        });
    }
    write_file(
        &dir.join("reconstruction.svg"),
        plot(
            "Data and reconstruction (first training sequence)",
            "frame",
            &series,
        )
        .as_bytes(),
    )?;
    let series = [Series {
        label: "objective".into(),
        points: report
            .objective
            .iter()
            .enumerate()
            .map(|(i, &f)| ((i + 1) as f64, f))
            .collect(),
        stems: false,
    }];
    write_file(
        &dir.join("objective.svg"),
        plot("Training objective per iteration", "iteration", &series).as_bytes(),
    )?;
    let seconds = |q: usize| rate.map_or(String::new(), |r| format!(" ({:.2} s)", q as f64 / r));
    let lengths: Vec<String> = report
        .lengths
        .iter()
        .map(|&q| format!("{q} frames{}", seconds(q)))
        .collect();
    let html = format!(
        "<!doctype html><html><head><meta charset=\"utf-8\"><title>stprim training report</title></head>\
         <body style=\"font-family:sans-serif;max-width:760px;margin:auto\"><h1>stprim training report</h1>\
         <p>{} primitive(s) kept: {}. {} iterations, objective {:.6e} → {:.6e}, {:.2} s. Data RMS {:.4}.</p>\
         <h2>Primitives</h2><img src=\"primitives.svg\"><h2>Activations</h2><img src=\"activations.svg\">\
         <h2>Data and reconstruction</h2><img src=\"reconstruction.svg\"><h2>Objective</h2><img src=\"objective.svg\">\
         </body></html>\n",
        report.kept,
        lengths.join(", "),
        report.objective.len(),
        report.objective.first().copied().unwrap_or(0.0),
        report.objective.last().copied().unwrap_or(0.0),
        report.seconds,
        report.scale
    );
    write_file(&dir.join("index.html"), html.as_bytes())
}

/// The report of a training run, on its first sequence (re-encoded with the
/// final dictionary at δ_train).
pub fn write_training_report(
    dir: &Path,
    dict: &Dictionary,
    report: &crate::learn::train::TrainReport,
    frames: &[f64],
    delta: f64,
    mocap: bool,
) -> Result<()> {
    let enc = encode(dict, frames, None, delta)?;
    write_report(
        dir,
        dict,
        report,
        frames,
        &enc.activations,
        mocap.then_some(crate::io::mocap::CMU_RATE),
    )
}
