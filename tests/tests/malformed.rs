//! Malformed inputs through the CLI: each is refused with exit code 1 and a
//! message that names the file (and the line where there is one), without
//! a panic, a huge allocation or a flood of output.

use stprim_tests::{repo, run_cli, temp_dir};

const BVH_HEAD: &str = "HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0 0\n  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n  JOINT Knee\n  {\n    OFFSET 0 -1 0\n    CHANNELS 1 Xrotation\n    End Site\n    {\n      OFFSET 0 -1 0\n    }\n  }\n}\nMOTION\n";

/// Runs `args` (where `{}` stands for `file`) and checks the refusal.
fn refused(args: &[&str], file: &std::path::Path, wanted: &str) {
    let path = file.to_str().unwrap();
    let args: Vec<&str> = args
        .iter()
        .map(|a| if *a == "{}" { path } else { a })
        .collect();
    let (code, out, err) = run_cli(&args);
    assert_eq!(code, 1, "{args:?}: {out}{err}");
    assert!(err.contains(path), "names the file: {err}");
    assert!(err.contains(wanted), "{wanted:?} in {err}");
    assert!(err.len() < 1000, "a short message: {} bytes", err.len());
}

#[test]
fn malformed_inputs_are_refused_with_the_file_and_line() {
    let dir = temp_dir("malformed");
    let dict = repo("data/example/dict.json");
    let dict = dict.to_str().unwrap();
    let write = |name: &str, bytes: &[u8]| {
        let p = dir.join(name);
        std::fs::write(&p, bytes).unwrap();
        p
    };
    let train = |p: &std::path::Path, out: &std::path::Path| {
        vec![
            "train".to_string(),
            "--input".into(),
            p.to_str().unwrap().into(),
            "--length".into(),
            "2".into(),
            "--out".into(),
            out.to_str().unwrap().into(),
        ]
    };
    let out = dir.join("d.json");

    // A BVH whose frame count would allocate exabytes: the file has 2.
    let bvh = write(
        "huge.bvh",
        format!("{BVH_HEAD}Frames: 18446744073709551615\nFrame Time: 0.01\n0 1 2 3 4 5 6\n1 1 2 3 4 5 7\n")
            .as_bytes(),
    );
    let args = train(&bvh, &out);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    refused(&args, &bvh, "");

    // An AMC frame number at the top of the range.
    let asf = std::fs::read_to_string(repo("data/cmu/35.asf")).unwrap();
    write("35.asf", asf.as_bytes());
    let amc = write(
        "35_99.amc",
        b":FULLY-SPECIFIED\n:DEGREES\n18446744073709551615\nroot 0 0 0 0 0 0\n",
    );
    let args = train(&amc, &out);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    refused(&args, &amc, "too large");

    // Finite values whose energy overflows.
    let big = write("big.csv", b"a,b,c,d\n1,2,3,4\n1e308,1e308,0,0\n");
    refused(
        &["encode", "--dict", dict, "--input", "{}"],
        &big,
        "overflows",
    );

    // A 100 000-character number is quoted in part.
    let mut long = b"1,2,3,4\n".to_vec();
    long.extend(std::iter::repeat_n(b'7', 100_000));
    long.extend_from_slice(b"x,1,2,3\n");
    let long = write("long.csv", &long);
    refused(
        &["encode", "--dict", dict, "--input", "{}"],
        &long,
        "(100001 characters)",
    );

    // A blob whose magic is damaged is neither JSON nor a blob.
    let mut blob = std::fs::read(repo("firmware/data/cmu35.bin")).unwrap();
    blob[0] = b'X';
    let blob = write("bad.bin", &blob);
    refused(&["inspect", "{}"], &blob, "not a dictionary");
    let frames = repo("data/example/frames.csv");
    refused(
        &[
            "encode",
            "--dict",
            "{}",
            "--input",
            frames.to_str().unwrap(),
        ],
        &blob,
        "not a dictionary",
    );

    // Lengths longer than the data.
    let short = write("short.csv", b"1,2\n3,4\n5,6\n");
    refused(
        &[
            "train",
            "--input",
            "{}",
            "--length",
            "9",
            "--out",
            out.to_str().unwrap(),
        ],
        &short,
        "",
    );

    // A small dictionary whose solve would need gigabytes: 2 000 one-frame
    // primitives over 120 frames, and one primitive of 10⁶ frames. Refused
    // with the sizes before anything is allocated.
    let many = format!(
        "{{\"primitives\": [{}]}}",
        (0..2000)
            .map(|k| format!("{{\"weights\": [[{}]]}}", 1.0 + 0.001 * f64::from(k)))
            .collect::<Vec<_>>()
            .join(",")
    );
    let many = write("many.json", many.as_bytes());
    let long = format!(
        "{{\"primitives\": [{{\"weights\": [{}]}}]}}",
        vec!["[0.001]"; 1_000_000].join(",")
    );
    let long = write("long.json", long.as_bytes());
    let frames = write("f120.csv", "0.5\n".repeat(120).as_bytes());
    for d in [&many, &long] {
        let (code, out, err) = run_cli(&[
            "encode",
            "--dict",
            d.to_str().unwrap(),
            "--input",
            frames.to_str().unwrap(),
        ]);
        assert_eq!(code, 1, "{out}{err}");
        assert!(
            err.contains("f120.csv")
                && err.contains("MiB of memory")
                && err.contains("over the limit of 4096 MiB"),
            "{err}"
        );
    }
}

#[test]
fn a_dictionary_without_primitives_is_not_exported() {
    let dir = temp_dir("malformed-empty");
    let empty = dir.join("empty.json");
    std::fs::write(&empty, r#"{"primitives": [], "channel_names": ["x", "y"]}"#).unwrap();
    let out = dir.join("empty.bin");
    refused(
        &["export", "--dict", "{}", "--out", out.to_str().unwrap()],
        &empty,
        "no primitives",
    );
    assert!(!out.exists());
    let (code, shown, err) = run_cli(&["inspect", empty.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    assert!(
        shown.contains("no primitives: well-formed, but encode, stream and a device refuse it"),
        "{shown}"
    );
}
