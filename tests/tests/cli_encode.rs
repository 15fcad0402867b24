//! `stprim encode` end to end: files in, JSON and CSV out, compared with the
//! Clarabel oracle on random instances (seeds shift with STPRIM_TEST_SEED).

use stprim_tests::{oracle, random_instance, run_cli, seed_base, temp_dir, Shape};

/// `stprim encode --dict DICT --input FRAMES [--mask MASK] EXTRA.. --json`:
/// its one JSON object, or what it printed on standard error.
fn encode_json(
    dict: &str,
    frames: &str,
    mask: Option<&str>,
    extra: &[&str],
) -> Result<serde_json::Value, String> {
    let mut args = vec!["encode", "--dict", dict, "--input", frames, "--json"];
    if let Some(m) = mask {
        args.extend(["--mask", m]);
    }
    args.extend(extra);
    let (code, stdout, stderr) = run_cli(&args);
    if code != 0 {
        return Err(stderr);
    }
    serde_json::from_str(stdout.trim()).map_err(|e| format!("not one JSON object: {e}"))
}

#[test]
fn encode_json_objective_matches_oracle() {
    let base = seed_base(1000);
    for k in 0..16u64 {
        let seed = base + k;
        let masked = k % 2 == 1;
        let delta = if k % 4 < 2 { 1.0 } else { 1.3 };
        let shape = Shape {
            channels: 1 + (seed % 4) as usize,
            lengths: vec![3 + (seed % 5) as usize, 6 + (seed % 7) as usize],
            frames: 30 + (seed % 30) as usize,
            delta,
            missing: if masked { 0.2 } else { 0.0 },
            noise: 0.1,
        };
        let inst = random_instance(seed, &shape);
        let dir = temp_dir("encode");
        let (dict, frames, mask) = inst.write_files(&dir);
        let out = dir.join("a.csv");
        let out_s = out.display().to_string();
        let delta_s = delta.to_string();
        let v = encode_json(
            &dict,
            &frames,
            mask.as_deref(),
            &["--delta", &delta_s, "--out", &out_s],
        )
        .unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        for key in [
            "objective",
            "gap",
            "iterations",
            "frames",
            "active",
            "seconds",
        ] {
            assert!(v.get(key).is_some(), "missing {key}");
        }
        let orc = oracle(&inst);
        let ours = v["objective"].as_f64().unwrap();
        let rel = inst.relative_excess(ours, orc.objective, 1e-14).abs();
        assert!(
            rel < 1e-4,
            "seed {seed} masked {masked} δ {delta}: {ours} vs {}",
            orc.objective
        );
        assert_eq!(v["frames"].as_u64().unwrap() as usize, inst.frame_count());
        // The CSV alone reproduces the objective (interop: any tool can
        // rebuild ŷ from the JSON dictionary and the activations CSV).
        let a = inst.activations_from_csv(&out);
        let from_csv = inst.dense_objective(&a);
        assert!(
            (from_csv - ours).abs() <= 1e-9 * ours.max(1.0),
            "seed {seed}: {from_csv} vs {ours}"
        );
        assert_eq!(
            a.iter().filter(|&&x| x != 0.0).count(),
            v["active"].as_u64().unwrap() as usize
        );
        assert!(inst.dense_violation(&a) <= 1e-9);
        let _ = std::fs::remove_dir_all(&dir);
    }
}

#[test]
fn export_inspect_and_encode_from_blob() {
    let inst = random_instance(
        seed_base(77),
        &Shape {
            channels: 3,
            lengths: vec![6, 9],
            frames: 50,
            delta: 1.3,
            missing: 0.0,
            noise: 0.1,
        },
    );
    let dir = temp_dir("export");
    let (dict, frames, _) = inst.write_files(&dir);
    let bin = dir.join("d.bin").display().to_string();
    let (code, out, err) = run_cli(&["export", "--dict", &dict, "--out", &bin]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("CRC-32"));
    let (code, out, _) = run_cli(&["inspect", &bin, "--json"]);
    assert_eq!(code, 0);
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["channels"], 3);
    assert_eq!(v["lengths"], serde_json::json!([6, 9]));
    assert_eq!(v["kind"], "blob");
    // Values as written, whatever the blob's f32 holds.
    let (code, text, _) = run_cli(&["inspect", &bin]);
    assert_eq!(code, 0);
    assert!(text.contains("delta 1.3,"), "{text}");
    assert!(!text.contains("1.2999"), "{text}");
    let (code, out2, _) = run_cli(&["inspect", &dict, "--json"]);
    assert_eq!(code, 0);
    let v2: serde_json::Value = serde_json::from_str(out2.trim()).unwrap();
    assert_eq!(
        v2["crc32"], v["crc32"],
        "a JSON's blob CRC is the exported blob's"
    );
    // Encoding with the f32-rounded blob gives nearly the same objective.
    let (c1, o1, _) = run_cli(&["encode", "--dict", &dict, "--input", &frames, "--json"]);
    let (c2, o2, _) = run_cli(&["encode", "--dict", &bin, "--input", &frames, "--json"]);
    assert_eq!((c1, c2), (0, 0));
    let f1 = serde_json::from_str::<serde_json::Value>(o1.trim()).unwrap()["objective"]
        .as_f64()
        .unwrap();
    let f2 = serde_json::from_str::<serde_json::Value>(o2.trim()).unwrap()["objective"]
        .as_f64()
        .unwrap();
    assert!((f1 - f2).abs() < 1e-4 * f1, "{f1} vs {f2}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn errors_name_file_and_line() {
    let inst = random_instance(
        5,
        &Shape {
            channels: 2,
            lengths: vec![4],
            frames: 12,
            delta: 1.0,
            missing: 0.0,
            noise: 0.1,
        },
    );
    let dir = temp_dir("errors");
    let (dict, frames, _) = inst.write_files(&dir);
    // A short row.
    let bad = dir.join("bad.csv");
    std::fs::write(&bad, "a,b\n1,2\n3\n").unwrap();
    let bad_s = bad.display().to_string();
    let (code, _, err) = run_cli(&["encode", "--dict", &dict, "--input", &bad_s]);
    assert_ne!(code, 0);
    assert!(
        err.contains("bad.csv:3") && err.contains("expected 2 values, found 1"),
        "{err}"
    );
    // A non-number.
    std::fs::write(&bad, "1,2\n3,x4\n").unwrap();
    let (code, _, err) = run_cli(&["encode", "--dict", &dict, "--input", &bad_s]);
    assert_ne!(code, 0);
    assert!(
        err.contains("bad.csv:2") && err.contains("column 2") && err.contains("not a number"),
        "{err}"
    );
    // An infinite value (NaN is a gap: see gaps_and_npy_arrays_…).
    std::fs::write(&bad, "1,2\ninf,4\n").unwrap();
    let (code, _, err) = run_cli(&["encode", "--dict", &dict, "--input", &bad_s]);
    assert_ne!(code, 0);
    assert!(
        err.contains("bad.csv:2") && err.contains("not a finite number"),
        "{err}"
    );
    // Wrong channel count.
    std::fs::write(&bad, "1,2,3\n").unwrap();
    let (code, _, err) = run_cli(&["encode", "--dict", &dict, "--input", &bad_s]);
    assert_ne!(code, 0);
    assert!(
        err.contains("bad.csv:1") && err.contains("expected 2"),
        "{err}"
    );
    // Mask of the wrong length, and a bad mask value.
    let mask = dir.join("m.csv");
    std::fs::write(&mask, "1\n0\n").unwrap();
    let mask_s = mask.display().to_string();
    let (code, _, err) = run_cli(&[
        "encode", "--dict", &dict, "--input", &frames, "--mask", &mask_s,
    ]);
    assert_ne!(code, 0);
    assert!(
        err.contains("m.csv") && err.contains("2 mask rows") && err.contains("12 frames"),
        "{err}"
    );
    std::fs::write(&mask, "1\n2\n").unwrap();
    let (code, _, err) = run_cli(&[
        "encode", "--dict", &dict, "--input", &frames, "--mask", &mask_s,
    ]);
    assert_ne!(code, 0);
    assert!(
        err.contains("m.csv:2") && err.contains("expected 0 or false (missing), 1 or true"),
        "{err}"
    );
    // Malformed JSON: line and column.
    let bad_dict = dir.join("bad.json");
    std::fs::write(
        &bad_dict,
        "{\"primitives\": [\n  {\"weights\": [[1, 2], [3]]},\n  {\"weights\": [[1, 2]] \n}",
    )
    .unwrap();
    let bd = bad_dict.display().to_string();
    let (code, _, err) = run_cli(&["encode", "--dict", &bd, "--input", &frames]);
    assert_ne!(code, 0);
    assert!(err.contains("bad.json:4:"), "{err}");
    std::fs::write(
        &bad_dict,
        "{\"primitives\": [{\"weights\": [[1, 2], [3]]}]}",
    )
    .unwrap();
    let (code, _, err) = run_cli(&["encode", "--dict", &bd, "--input", &frames]);
    assert_ne!(code, 0);
    assert!(
        err.contains("bad.json") && err.contains("primitive 0, frame 1: expected 2 values"),
        "{err}"
    );
    std::fs::write(
        &bad_dict,
        "{\"primitives\": [{\"weights\": [[1, 2]], \"wieghts\": 1}]}",
    )
    .unwrap();
    let (code, _, err) = run_cli(&["inspect", &bd]);
    assert_ne!(code, 0);
    assert!(err.contains("unknown field `wieghts`"), "{err}");
    // Corrupt blob: the CRC error names the file.
    let bin = dir.join("d.bin");
    let bin_s = bin.display().to_string();
    assert_eq!(run_cli(&["export", "--dict", &dict, "--out", &bin_s]).0, 0);
    let mut bytes = std::fs::read(&bin).unwrap();
    bytes[40] ^= 4;
    std::fs::write(&bin, &bytes).unwrap();
    let (code, _, err) = run_cli(&["inspect", &bin_s]);
    assert_ne!(code, 0);
    assert!(
        err.contains("d.bin") && err.contains("CRC mismatch"),
        "{err}"
    );
    bytes.truncate(30);
    std::fs::write(&bin, &bytes).unwrap();
    let (code, _, err) = run_cli(&["encode", "--dict", &bin_s, "--input", &frames]);
    assert_ne!(code, 0);
    assert!(err.contains("d.bin") && err.contains("truncated"), "{err}");
    // Missing file.
    let (code, _, err) = run_cli(&[
        "encode",
        "--dict",
        "/nonexistent/d.json",
        "--input",
        &frames,
    ]);
    assert_ne!(code, 0);
    assert!(err.contains("/nonexistent/d.json: cannot read"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn masks_as_numpy_and_pandas_write_them_mean_the_same() {
    let shape = Shape {
        channels: 2,
        lengths: vec![4, 7],
        frames: 40,
        delta: 1.3,
        missing: 0.25,
        noise: 0.1,
    };
    let inst = random_instance(seed_base(1900), &shape);
    let dir = temp_dir("encode-masks");
    let (dict, frames, mask) = inst.write_files(&dir);
    let mask = mask.expect("a masked instance");
    let observed: Vec<bool> = std::fs::read_to_string(&mask)
        .unwrap()
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| l.trim() == "1")
        .collect();
    assert!(observed.contains(&false) && observed.contains(&true));
    let objective = |mask: &str| {
        let (code, out, err) = run_cli(&[
            "encode", "--dict", &dict, "--input", &frames, "--mask", mask, "--json",
        ]);
        assert_eq!(code, 0, "{err}");
        let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
        (
            v["objective"].as_f64().unwrap(),
            v["masked_frames"].as_u64().unwrap(),
        )
    };
    let reference = objective(&mask);
    assert_eq!(
        reference.1 as usize,
        observed.iter().filter(|&&o| !o).count()
    );
    // numpy.savetxt's default format, and pandas' to_csv of a bool column.
    let numpy: String = observed
        .iter()
        .map(|&o| format!("{:.18e}\n", if o { 1.0 } else { 0.0 }))
        .collect();
    let pandas: String = std::iter::once("observed\n".to_string())
        .chain(
            observed
                .iter()
                .map(|&o| format!("{}\n", if o { "True" } else { "False" })),
        )
        .collect();
    for (name, text) in [("numpy.csv", numpy), ("pandas.csv", pandas)] {
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        assert_eq!(objective(path.to_str().unwrap()), reference, "{name}");
    }
}

/// A CSV of frames as written by `--reconstruction`/`--residual`: rows of
/// values, `None` for a row of empty fields.
fn read_rows(path: &std::path::Path) -> Vec<Option<Vec<f64>>> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            if f.iter().all(|x| x.is_empty()) {
                None
            } else {
                Some(f.iter().map(|x| x.parse().unwrap()).collect())
            }
        })
        .collect()
}

#[test]
fn reconstruction_and_residual_add_up_to_the_data_and_the_objective() {
    let shape = Shape {
        channels: 3,
        lengths: vec![5, 8],
        frames: 60,
        delta: 1.3,
        missing: 0.2,
        noise: 0.1,
    };
    let inst = random_instance(seed_base(2000), &shape);
    let dir = temp_dir("encode-fit");
    let (dict, frames, mask) = inst.write_files(&dir);
    let mask = mask.unwrap();
    let (r, e) = (dir.join("r.csv"), dir.join("e.csv"));
    let (code, out, err) = run_cli(&[
        "encode",
        "--dict",
        &dict,
        "--input",
        &frames,
        "--mask",
        &mask,
        "--reconstruction",
        r.to_str().unwrap(),
        "--residual",
        e.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    let objective = serde_json::from_str::<serde_json::Value>(out.trim()).unwrap()["objective"]
        .as_f64()
        .unwrap();
    let (yhat, residual) = (read_rows(&r), read_rows(&e));
    let data = read_rows(std::path::Path::new(&frames));
    assert_eq!((yhat.len(), residual.len()), (60, 60));
    let mut half_sq = 0.0;
    let mut masked = 0;
    for t in 0..60 {
        let fit = yhat[t].as_ref().expect("ŷ on every frame");
        match &residual[t] {
            None => masked += 1,
            Some(res) => {
                let y = data[t].as_ref().unwrap();
                for c in 0..3 {
                    assert!((fit[c] + res[c] - y[c]).abs() <= 1e-7 * (1.0 + y[c].abs()));
                    half_sq += 0.5 * res[c] * res[c];
                }
            }
        }
    }
    assert_eq!(
        masked,
        inst.mask.as_ref().unwrap().iter().filter(|&&o| !o).count()
    );
    assert!(
        (half_sq - objective).abs() <= 1e-6 * objective,
        "{half_sq} vs {objective}"
    );
}

#[test]
fn a_raw_motion_is_reconstructed_in_its_own_channels() {
    let dir = temp_dir("encode-raw-fit");
    let r = dir.join("r.csv");
    let e = dir.join("e.csv");
    let dict = stprim_tests::repo("firmware/data/cmu35.json");
    let input = stprim_tests::repo("data/cmu/35_02.amc");
    let (code, _, err) = run_cli(&[
        "encode",
        "--dict",
        dict.to_str().unwrap(),
        "--input",
        input.to_str().unwrap(),
        "--reconstruction",
        r.to_str().unwrap(),
        "--residual",
        e.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let header = std::fs::read_to_string(&r).unwrap();
    let header = header.lines().next().unwrap();
    assert_eq!(header.split(',').count(), 59, "{header}");
    assert!(
        header.starts_with("lowerback_rx") || !header.starts_with("ch0"),
        "{header}"
    );
    let (yhat, residual) = (read_rows(&r), read_rows(&e));
    assert_eq!(yhat.len(), residual.len());
    // The fit explains most of the motion: residual energy well below the
    // motion's own (about the mean).
    let (mut res, mut var) = (0.0, 0.0);
    let rows: Vec<Vec<f64>> = yhat
        .iter()
        .zip(&residual)
        .map(|(f, e)| {
            f.as_ref()
                .unwrap()
                .iter()
                .zip(e.as_ref().unwrap())
                .map(|(a, b)| a + b)
                .collect()
        })
        .collect();
    let mean: Vec<f64> = (0..59)
        .map(|c| rows.iter().map(|r| r[c]).sum::<f64>() / rows.len() as f64)
        .collect();
    for (row, e) in rows.iter().zip(&residual) {
        for c in 0..59 {
            res += e.as_ref().unwrap()[c].powi(2);
            var += (row[c] - mean[c]).powi(2);
        }
    }
    assert!(res < 0.5 * var, "residual {res} of {var}");
}

#[test]
fn encode_writes_the_occurrences_of_the_true_onsets() {
    let base = seed_base(2100);
    for seed in base..base + 3 {
        let dir = temp_dir("encode-occurrences");
        let (code, _, err) = run_cli(&[
            "synth",
            "--out-dir",
            dir.to_str().unwrap(),
            "--seed",
            &seed.to_string(),
        ]);
        assert_eq!(code, 0, "{err}");
        let occ = dir.join("occ.csv");
        let (code, out, err) = run_cli(&[
            "encode",
            "--dict",
            dir.join("dict.json").to_str().unwrap(),
            "--input",
            dir.join("frames.csv").to_str().unwrap(),
            "--occurrences",
            occ.to_str().unwrap(),
            "--json",
        ]);
        assert_eq!(code, 0, "{err}");
        let listed = serde_json::from_str::<serde_json::Value>(out.trim()).unwrap()["occurrences"]
            .as_array()
            .unwrap()
            .len();
        let rows = |path: &std::path::Path| -> Vec<(usize, f64)> {
            std::fs::read_to_string(path)
                .unwrap()
                .lines()
                .skip(1)
                .map(|l| {
                    let f: Vec<&str> = l.split(',').collect();
                    (f[0].parse().unwrap(), f[1].parse().unwrap())
                })
                .collect()
        };
        let found = rows(&occ);
        let truth = rows(&dir.join("truth.csv"));
        assert_eq!(found.len(), listed);
        let hits = found
            .iter()
            .filter(|(p, o)| truth.iter().any(|(q, t)| p == q && (o - t).abs() <= 3.0))
            .count();
        let precision = hits as f64 / found.len().max(1) as f64;
        let recall = hits as f64 / truth.len() as f64;
        let f1 = 2.0 * precision * recall / (precision + recall).max(1e-12);
        assert!(f1 >= 0.95, "seed {seed}: {found:?} vs {truth:?}");
    }
}

/// A `.npy` file built by hand from the format's definition (magic,
/// version 1.0, a little-endian header length, the header dict padded with
/// spaces to a multiple of 64 bytes and ended by a newline, then the data).
fn npy_file(descr: &str, fortran: bool, shape: &[usize], data: &[u8]) -> Vec<u8> {
    let dims = match shape {
        [n] => format!("({n},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(|n| n.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let order = if fortran { "True" } else { "False" };
    let mut header = format!("{{'descr': '{descr}', 'fortran_order': {order}, 'shape': {dims}, }}");
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(data);
    out
}

/// The `<f8` values of a `.npy` file, read by hand.
fn npy_values(bytes: &[u8]) -> Vec<f64> {
    assert_eq!(&bytes[..8], b"\x93NUMPY\x01\x00");
    let len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    let header = std::str::from_utf8(&bytes[10..10 + len]).unwrap();
    assert!(header.contains("'descr': '<f8'"), "{header}");
    assert!(header.contains("'fortran_order': False"), "{header}");
    bytes[10 + len..]
        .chunks_exact(8)
        .map(|b| f64::from_le_bytes(b.try_into().unwrap()))
        .collect()
}

#[test]
fn gaps_and_npy_arrays_mean_what_the_mask_means() {
    let shape = Shape {
        channels: 2,
        lengths: vec![4, 6],
        frames: 36,
        delta: 1.3,
        missing: 0.25,
        noise: 0.1,
    };
    let inst = random_instance(seed_base(1950), &shape);
    let dir = temp_dir("encode-gaps");
    let (dict, frames, mask) = inst.write_files(&dir);
    let mask = mask.expect("a masked instance");
    let observed: Vec<bool> = std::fs::read_to_string(&mask)
        .unwrap()
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| l.trim() == "1")
        .collect();
    let rows: Vec<Vec<f64>> = read_rows(std::path::Path::new(&frames))
        .into_iter()
        .map(Option::unwrap)
        .collect();
    let missing = observed.iter().filter(|&&o| !o).count() as u64;
    assert!(missing >= 2);
    let encode = |input: &str, mask: Option<&str>| {
        let out = dir.join("a.csv");
        let out_s = out.to_str().unwrap().to_string();
        let mut args = vec![
            "encode", "--dict", &dict, "--input", input, "--out", &out_s, "--json",
        ];
        if let Some(m) = mask {
            args.extend(["--mask", m]);
        }
        let (code, stdout, err) = run_cli(&args);
        (
            code,
            stdout,
            err,
            std::fs::read_to_string(&out).unwrap_or_default(),
        )
    };
    let (code, out, err, reference) = encode(&frames, Some(&mask));
    assert_eq!(code, 0, "{err}");
    let summary: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(summary["masked_frames"], missing);
    let same = |what: &str, (code, out, err, acts): (i32, String, String, String)| {
        assert_eq!(code, 0, "{what}: {err}");
        let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
        assert_eq!(v["masked_frames"], missing, "{what}");
        assert_eq!(v["objective"], summary["objective"], "{what}");
        assert_eq!(acts, reference, "{what}: the same activations");
    };

    // Gaps as numpy and pandas write them (nan, NaN, empty fields) are
    // missing frames, with or without the mask.
    let mut gaps = String::from("x,y\n");
    let mut k = 0;
    for (row, &o) in rows.iter().zip(&observed) {
        if o {
            gaps += &format!("{},{}\n", row[0], row[1]);
        } else {
            gaps += ["nan,nan\n", "NaN,1.5\n", ",\n"][k % 3];
            k += 1;
        }
    }
    let gaps_csv = dir.join("gaps.csv");
    std::fs::write(&gaps_csv, &gaps).unwrap();
    let gaps_csv = gaps_csv.to_str().unwrap();
    same("gaps", encode(gaps_csv, None));
    same("gaps and the mask", encode(gaps_csv, Some(&mask)));
    let all = dir.join("all.csv");
    std::fs::write(&all, "1\n".repeat(rows.len())).unwrap();
    let (code, _, err, _) = encode(gaps_csv, Some(all.to_str().unwrap()));
    let first_gap = observed.iter().position(|&o| !o).unwrap();
    assert_ne!(code, 0);
    assert!(
        err.contains(&format!("gaps.csv:{}:", first_gap + 2)) && err.contains("all.csv"),
        "a gap the mask keeps is named by its line: {err}"
    );

    // The same frames as .npy arrays: float64 little- and big-endian, NaN
    // in the gaps; the mask as bool.
    let value = |t: usize, c: usize| if observed[t] { rows[t][c] } else { f64::NAN };
    let (l, d) = (rows.len(), 2);
    let le: Vec<u8> = (0..l)
        .flat_map(|t| (0..d).flat_map(move |c| value(t, c).to_le_bytes()))
        .collect();
    let be: Vec<u8> = (0..l)
        .flat_map(|t| (0..d).flat_map(move |c| value(t, c).to_be_bytes()))
        .collect();
    let bools: Vec<u8> = observed.iter().map(|&o| u8::from(o)).collect();
    for (name, bytes) in [
        ("le.npy", npy_file("<f8", false, &[l, d], &le)),
        ("be.npy", npy_file(">f8", false, &[l, d], &be)),
        ("mask.npy", npy_file("|b1", false, &[l], &bools)),
    ] {
        std::fs::write(dir.join(name), bytes).unwrap();
    }
    let path = |n: &str| dir.join(n).to_str().unwrap().to_string();
    same("<f8 .npy", encode(&path("le.npy"), None));
    same(">f8 .npy", encode(&path("be.npy"), None));
    same(
        ".npy and a .npy mask",
        encode(&path("le.npy"), Some(&path("mask.npy"))),
    );
    // float32 in Fortran order: the same as the CSV of the f32 values.
    let f32s: Vec<u8> = (0..d)
        .flat_map(|c| (0..l).flat_map(move |t| (value(t, c) as f32).to_le_bytes()))
        .collect();
    std::fs::write(dir.join("f32.npy"), npy_file("<f4", true, &[l, d], &f32s)).unwrap();
    let mut narrowed = String::from("x,y\n");
    for t in 0..l {
        narrowed += &format!(
            "{},{}\n",
            f64::from(value(t, 0) as f32),
            f64::from(value(t, 1) as f32)
        );
    }
    std::fs::write(dir.join("f32.csv"), narrowed.replace("NaN", "nan")).unwrap();
    let (_, a, _, acts_a) = encode(&path("f32.npy"), None);
    let (_, b, _, acts_b) = encode(&path("f32.csv"), None);
    let objective =
        |s: &str| serde_json::from_str::<serde_json::Value>(s.trim()).unwrap()["objective"].clone();
    assert_eq!(objective(&a), objective(&b), "<f4 Fortran order");
    assert_eq!(acts_a, acts_b);

    // The residual as .npy: the CSV's values, NaN in the missing frames.
    let (csv, npy) = (dir.join("r.csv"), dir.join("r.npy"));
    for r in [&csv, &npy] {
        let (code, _, err) = run_cli(&[
            "encode",
            "--dict",
            &dict,
            "--input",
            gaps_csv,
            "--residual",
            r.to_str().unwrap(),
        ]);
        assert_eq!(code, 0, "{err}");
    }
    let from_npy = npy_values(&std::fs::read(&npy).unwrap());
    let from_csv = read_rows(&csv);
    assert_eq!(from_npy.len(), l * d);
    for (t, row) in from_csv.iter().enumerate() {
        match row {
            None => assert!(
                from_npy[t * d..(t + 1) * d].iter().all(|v| v.is_nan()),
                "row {t}"
            ),
            Some(v) => {
                for c in 0..d {
                    let x = from_npy[t * d + c];
                    assert!(
                        (x - v[c]).abs() <= 1e-8 * v[c].abs().max(1.0),
                        "row {t}: {x} vs {}",
                        v[c]
                    );
                }
            }
        }
    }
}

/// `--tolerance` is the relative gap `stprim encode` certifies, and the
/// solve, which starts from the streaming encoder's answer, reaches
/// Clarabel's optimum within it: sequences long enough for the solver's
/// rounds, some masked, at both coverage bounds. Values that are not a
/// relative gap are refused, naming the flag.
#[test]
fn encode_certifies_the_tolerance_asked_for() {
    let base = seed_base(3300);
    for k in 0..6u64 {
        let seed = base + k;
        let shape = Shape {
            channels: 2 + (seed % 3) as usize,
            lengths: vec![8 + (seed % 9) as usize, 14 + (seed % 11) as usize],
            frames: 250 + (seed % 150) as usize,
            delta: if k % 2 == 0 { 1.3 } else { 1.0 },
            missing: if k % 3 == 2 { 0.1 } else { 0.0 },
            noise: 0.1,
        };
        let inst = random_instance(seed, &shape);
        let dir = temp_dir("encode-tolerance");
        let (dict, frames, mask) = inst.write_files(&dir);
        let orc = oracle(&inst);
        let delta_s = shape.delta.to_string();
        for tolerance in [1e-5, 1e-9] {
            let tol_s = tolerance.to_string();
            let v = encode_json(
                &dict,
                &frames,
                mask.as_deref(),
                &["--delta", &delta_s, "--tolerance", &tol_s],
            )
            .unwrap_or_else(|e| panic!("seed {seed}: {e}"));
            let (ours, gap) = (v["objective"].as_f64().unwrap(), v["gap"].as_f64().unwrap());
            let floor = 1e-14 * inst.energy();
            assert!(
                gap <= tolerance * ours + floor,
                "seed {seed}, --tolerance {tolerance}: certified gap {gap} of {ours}"
            );
            // Clarabel's optimum is good to about 1e-8 relative.
            let excess = inst.relative_excess(ours, orc.objective, 1e-14);
            assert!(
                (-1e-8..=tolerance + 1e-8).contains(&excess),
                "seed {seed}, --tolerance {tolerance}: {ours} vs Clarabel's {} ({excess:.2e})",
                orc.objective
            );
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
    let shape = Shape {
        channels: 2,
        lengths: vec![4, 6],
        frames: 40,
        delta: 1.3,
        missing: 0.0,
        noise: 0.1,
    };
    let inst = random_instance(5, &shape);
    let dir = temp_dir("encode-tolerance-bad");
    let (dict, frames, _) = inst.write_files(&dir);
    for bad in ["0", "-1e-6", "1", "NaN", "inf"] {
        let (code, _, stderr) = run_cli(&[
            "encode",
            "--dict",
            &dict,
            "--input",
            &frames,
            &format!("--tolerance={bad}"),
        ]);
        assert_ne!(code, 0, "--tolerance {bad} was accepted");
        assert!(stderr.contains("--tolerance"), "{stderr}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
