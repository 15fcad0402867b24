//! BVH loading: channels from the hierarchy, frames, and errors that name the
//! file and line.

use std::path::Path;
use stprim::io::bvh::parse_bvh;

const SAMPLE: &str = "HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0 0\n  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n  JOINT Knee\n  {\n    OFFSET 0 -1 0\n    CHANNELS 1 Xrotation\n    End Site\n    {\n      OFFSET 0 -1 0\n    }\n  }\n}\nMOTION\nFrames: 3\nFrame Time: 0.0083333\n0 1 2 3 4 5 6\n1 1 2 3 4 5 7\n2 1 2 3 4 5 8\n";

#[test]
fn sample_loads() {
    let m = parse_bvh(SAMPLE, Path::new("s.bvh")).unwrap();
    assert_eq!(
        m.channels,
        [
            "Hips.Xposition",
            "Hips.Yposition",
            "Hips.Zposition",
            "Hips.Zrotation",
            "Hips.Xrotation",
            "Hips.Yrotation",
            "Knee.Xrotation"
        ]
    );
    assert_eq!(m.len(), 3);
    assert_eq!(m.values[13], 7.0);
    assert!((m.rate - 120.0).abs() < 0.01);
    // CRLF too.
    let crlf = SAMPLE.replace('\n', "\r\n");
    assert_eq!(parse_bvh(&crlf, Path::new("s.bvh")).unwrap(), m);
}

#[test]
fn malformed_bvh_names_file_and_line() {
    let p = Path::new("bad.bvh");
    let e = |t: &str| parse_bvh(t, p).unwrap_err().to_string();
    assert!(e("garbage\n").contains("bad.bvh:1:"));
    assert!(
        e(&SAMPLE.replace("CHANNELS 1 Xrotation", "CHANNELS 2 Xrotation"))
            .contains("bad.bvh:9: CHANNELS 2 lists 1 names")
    );
    assert!(e(&SAMPLE.replace("7\n2 1", "7 9\n2 1")).contains("bad.bvh:20: expected 7 values"));
    assert!(e(&SAMPLE.replace("1 1 2 3 4 5 7", "1 1 2 x 4 5 7"))
        .contains("bad.bvh:20: channel Hips.Zrotation: \"x\" is not a number"));
    assert!(e(&SAMPLE.replace("Frames: 3", "Frames: 4")).contains("declares 4 frames but has 3"));
    assert!(e(&SAMPLE[..SAMPLE.find("MOTION").unwrap()]).contains("truncated"));
    assert!(e(&SAMPLE.replace("Frame Time: 0.0083333", "Frame Tme: 1"))
        .contains("expected \"Frame Time:\""));
    assert!(e(&SAMPLE.replacen("}\n", "", 1)).contains("unbalanced"));
    // Byte damage never panics.
    let mut rng = stprim::synth::SplitMix::new(3);
    for _ in 0..500 {
        let mut b = SAMPLE.as_bytes().to_vec();
        for _ in 0..3 {
            let at = (rng.next_u64() % b.len() as u64) as usize;
            b[at] = b"0123 .-\n{}xE"[(rng.next_u64() % 12) as usize];
        }
        let _ = parse_bvh(&String::from_utf8_lossy(&b), p);
    }
}
