//! CMU ASF/AMC loading: every trial loads with 62 channels; malformed files
//! give errors naming the file and line.

use std::path::Path;
use stprim::io::mocap::{parse_amc, parse_asf, read_amc, read_asf};
use stprim_tests::repo;

#[test]
fn bundled_and_shared_trials_load() {
    let mut dirs = vec![repo("data/cmu")];
    // The shared data set, when this checkout sits beside it.
    let shared = repo("../shared/data/cmu");
    if shared.is_dir() {
        dirs.push(shared);
    }
    let mut loaded = 0;
    for dir in dirs {
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "amc") {
                let name = path.file_name().unwrap().to_string_lossy().to_string();
                let subject = &name[..2];
                let skeleton = read_asf(&dir.join(format!("{subject}.asf"))).unwrap();
                assert_eq!(skeleton.channels.len(), 62);
                let motion = read_amc(&path, &skeleton).unwrap();
                assert!(motion.len() > 100, "{name}");
                let m59 = motion.without_root_translation();
                assert_eq!(m59.channels.len(), 59);
                assert_eq!(m59.len(), motion.len());
                loaded += 1;
            }
        }
    }
    assert!(loaded >= 3);
    // Every bundled trial has the frame count SOURCES.md lists for it.
    let sources = std::fs::read_to_string(repo("data/cmu/SOURCES.md")).unwrap();
    let mut checked = 0;
    for line in sources.lines() {
        let cells: Vec<&str> = line.split('|').map(str::trim).collect();
        if cells.len() > 3 && cells[1].ends_with(".amc") {
            let frames: usize = cells[2].parse().unwrap();
            let path = repo(&format!("data/cmu/{}", cells[1]));
            // `held-out/35_05.amc`: the subject is the file's, not the directory's.
            let name = cells[1].rsplit('/').next().unwrap_or(cells[1]);
            let sk = read_asf(&repo(&format!("data/cmu/{}.asf", &name[..2]))).unwrap();
            assert_eq!(read_amc(&path, &sk).unwrap().len(), frames, "{}", cells[1]);
            checked += 1;
        }
    }
    assert_eq!(checked, 20);
}

#[test]
fn malformed_files_name_file_and_line() {
    let asf_text = std::fs::read_to_string(repo("data/cmu/35.asf")).unwrap();
    let amc_text = std::fs::read_to_string(repo("data/cmu/35_01.amc"))
        .unwrap()
        .replace("\r\n", "\n");
    let p = Path::new("x.amc");
    let sk = parse_asf(&asf_text, Path::new("35.asf")).unwrap();
    // LF works as well as CRLF.
    assert_eq!(parse_amc(&amc_text, p, &sk).unwrap().len(), 358);
    let lines: Vec<&str> = amc_text.lines().collect();
    // Unknown bone.
    let bad = amc_text.replacen("lowerback", "lowerbak", 1);
    let e = parse_amc(&bad, p, &sk).unwrap_err().to_string();
    assert!(
        e.starts_with("x.amc:6:") && e.contains("unknown bone \"lowerbak\""),
        "{e}"
    );
    // Short bone line.
    let bad = amc_text.replacen("rtibia 25.6934", "rtibia", 1);
    let e = parse_amc(&bad, p, &sk).unwrap_err().to_string();
    assert!(
        e.contains("x.amc:") && e.contains("expected 1 values, found 0"),
        "{e}"
    );
    // Non-number.
    let bad = amc_text.replacen("25.6934", "25.69x4", 1);
    let e = parse_amc(&bad, p, &sk).unwrap_err().to_string();
    assert!(e.contains("\"25.69x4\" is not a number"), "{e}");
    // Truncated: the last frame misses bones.
    let cut = lines[..lines.len() - 3].join("\n");
    let e = parse_amc(&cut, p, &sk).unwrap_err().to_string();
    assert!(e.contains("frame 358 has no line for bone"), "{e}");
    // Reordered frames.
    let bad = amc_text.replacen("\n2\n", "\n3\n", 1);
    let e = parse_amc(&bad, p, &sk).unwrap_err().to_string();
    assert!(e.contains("expected 2"), "{e}");
    // A repeated bone.
    let bad = amc_text.replacen("lowerback", "upperback", 1);
    let e = parse_amc(&bad, p, &sk).unwrap_err().to_string();
    assert!(e.contains("twice in frame 1"), "{e}");
    // Garbage.
    let e = parse_amc("hello world\n", p, &sk).unwrap_err().to_string();
    assert!(
        e.contains("x.amc:1:") && e.contains("before the first frame number"),
        "{e}"
    );
    let e = parse_asf("garbage\n", Path::new("g.asf"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("g.asf") && e.contains("not an ASF"), "{e}");
    let e = parse_asf(&asf_text[..asf_text.len() / 2], Path::new("h.asf"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("h.asf") && e.contains("truncated"), "{e}");
    // Random byte damage never panics.
    let mut rng = stprim::synth::SplitMix::new(1);
    for _ in 0..300 {
        let mut b = amc_text.clone().into_bytes();
        for _ in 0..5 {
            let at = (rng.next_u64() % b.len() as u64) as usize;
            b[at] = b"0123456789 .-\nxe"[(rng.next_u64() % 16) as usize];
        }
        let _ = parse_amc(&String::from_utf8_lossy(&b), p, &sk);
    }
}

/// Every value the loader returns is the number the AMC file holds for
/// that bone and degree of freedom, read here by splitting the text
/// (frames are the lines that are a number alone; a bone line's values are
/// in the order of its channels).
#[test]
fn every_amc_value_is_the_files_number() {
    let skeleton = read_asf(&repo("data/cmu/35.asf")).unwrap();
    for trial in ["35_01", "35_17", "09_03"] {
        let (asf, amc) = if trial.starts_with("09") {
            ("data/cmu/09.asf", format!("data/cmu/{trial}.amc"))
        } else {
            ("data/cmu/35.asf", format!("data/cmu/{trial}.amc"))
        };
        let skeleton = if trial.starts_with("09") {
            read_asf(&repo(asf)).unwrap()
        } else {
            skeleton.clone()
        };
        let motion = read_amc(&repo(&amc), &skeleton).unwrap();
        let text = std::fs::read_to_string(repo(&amc)).unwrap();
        let mut frames: Vec<std::collections::HashMap<String, Vec<f64>>> = Vec::new();
        for line in text.lines() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') || line.starts_with(':') {
                continue;
            }
            if line.parse::<u64>().is_ok() {
                frames.push(Default::default());
                continue;
            }
            let mut parts = line.split_whitespace();
            let bone = parts.next().unwrap().to_string();
            let values = parts.map(|v| v.parse::<f64>().unwrap()).collect();
            frames.last_mut().unwrap().insert(bone, values);
        }
        let c = motion.channels.len();
        assert_eq!(motion.values.len(), frames.len() * c, "{trial}");
        // Each channel's bone and its place among that bone's channels.
        let mut place = Vec::new();
        let mut seen = std::collections::HashMap::<String, usize>::new();
        for name in &motion.channels {
            let bone = name.split('.').next().unwrap().to_string();
            let k = seen.entry(bone.clone()).or_insert(0);
            place.push((bone, *k));
            *k += 1;
        }
        for (t, frame) in frames.iter().enumerate() {
            for (i, (bone, k)) in place.iter().enumerate() {
                let expected = frame[bone][*k];
                assert_eq!(
                    motion.values[t * c + i],
                    expected,
                    "{trial} frame {t} {}",
                    motion.channels[i]
                );
            }
        }
    }
}
