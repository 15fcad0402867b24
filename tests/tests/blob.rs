//! The device blob: round trips through the host and the fixed-capacity core
//! dictionary, and one specific error for every kind of corruption.

use stprim::synth::{generate, SynthSpec};
use stprim::Dictionary;
use stprim_core::blob::{crc32, BlobError, BlobView, Dimension, HEADER_LEN};
use stprim_core::dictionary::Dictionary as Fixed;

fn sample(seed: u64, preprocessing: bool) -> Dictionary {
    let mut d = generate(&SynthSpec {
        channels: 3,
        lengths: vec![5, 9, 2],
        frames: 10,
        noise: 0.0,
        seed,
        ..Default::default()
    })
    .dictionary;
    d.delta = Some(1.25);
    d.scale = Some(2.5);
    if preprocessing {
        d.preprocessing = Some(stprim::io::dictionary::Preprocessing {
            mean: vec![0.5, -1.0, 2.0, 0.25],
            basis: (0..12).map(|k| k as f64 * 0.1 - 0.5).collect(),
            raw_channel_names: None,
        });
    }
    d
}

/// Rewrites the CRC so that a deliberately edited blob passes the CRC check
/// and reaches the check under test.
fn reseal(bytes: &mut [u8]) {
    let n = bytes.len();
    let crc = crc32(&bytes[..n - 4]);
    bytes[n - 4..].copy_from_slice(&crc.to_le_bytes());
}

#[test]
fn round_trip_host_and_core() {
    for pre in [false, true] {
        let d = sample(3, pre);
        let bytes = d.to_blob().unwrap();
        let back = Dictionary::from_blob(&bytes).unwrap();
        assert_eq!(back.lengths, d.lengths);
        assert_eq!(back.channels, d.channels);
        for (a, b) in back.weights.iter().zip(&d.weights) {
            assert_eq!(*a, *b as f32 as f64, "weights round to f32 exactly");
        }
        assert_eq!(back.delta, Some(1.25));
        assert_eq!(back.scale, Some(2.5));
        assert_eq!(back.preprocessing.is_some(), pre);
        // Blob → host → blob is byte-identical.
        assert_eq!(back.to_blob().unwrap(), bytes);

        let mut fixed = Fixed::<3, 4, 16, 4>::new();
        fixed.load(&bytes).unwrap();
        let prims = fixed.primitives();
        assert_eq!(prims.lengths(), &[5, 9, 2]);
        for p in 0..3 {
            for q in 0..d.lengths[p] {
                for c in 0..3 {
                    let w = d.primitives().column(p, q)[c] as f32;
                    assert_eq!(prims.column(p, q)[c], w);
                }
            }
        }
        assert_eq!(fixed.crc(), BlobView::parse(&bytes).unwrap().crc());
        if pre {
            let raw = [1.0f32, 2.0, 3.0, 4.0];
            let mut y = [0.0f32; 3];
            fixed.project(&raw, &mut y).unwrap();
            let host = d
                .preprocessing
                .as_ref()
                .unwrap()
                .project(&[1.0, 2.0, 3.0, 4.0], 3);
            for (a, b) in y.iter().zip(&host) {
                assert!((*a as f64 - b).abs() < 1e-5);
            }
        }
    }
}

#[test]
fn json_round_trip() {
    let d = sample(5, true);
    let text = d.to_json();
    let back = Dictionary::from_json(text.as_bytes(), std::path::Path::new("x.json")).unwrap();
    assert_eq!(back, d);
}

#[test]
fn minimal_json_loads_as_is() {
    let text =
        r#"{"primitives": [{"weights": [[1, 2], [3, 4], [5, 6]]}, {"weights": [[0.5, -0.5]]}]}"#;
    let d = Dictionary::from_json(text.as_bytes(), std::path::Path::new("m.json")).unwrap();
    assert_eq!(d.channels, 2);
    assert_eq!(d.lengths, vec![3, 1]);
    assert_eq!(d.primitives().column(0, 2), &[5.0, 6.0]);
    assert_eq!(d.primitives().column(1, 0), &[0.5, -0.5]);
}

#[test]
fn every_corruption_has_its_own_error() {
    let good = sample(7, true).to_blob().unwrap();
    assert!(BlobView::parse(&good).is_ok());

    // Bad magic.
    let mut b = good.clone();
    b[0] = b'X';
    assert_eq!(BlobView::parse(&b).unwrap_err(), BlobError::BadMagic);

    // Unknown version.
    let mut b = good.clone();
    b[4] = 2;
    assert_eq!(
        BlobView::parse(&b).unwrap_err(),
        BlobError::UnsupportedVersion(2)
    );

    // Unknown flags.
    let mut b = good.clone();
    b[6] |= 0x80;
    assert_eq!(
        BlobView::parse(&b).unwrap_err(),
        BlobError::UnknownFlags(0x81)
    );

    // Truncated at every length, including inside the header.
    for cut in 0..good.len() {
        let e = BlobView::parse(&good[..cut]).unwrap_err();
        assert!(
            matches!(e, BlobError::Truncated { .. }),
            "cut at {cut}: {e:?}"
        );
    }

    // Trailing bytes.
    let mut b = good.clone();
    b.push(0);
    assert!(matches!(
        BlobView::parse(&b).unwrap_err(),
        BlobError::TrailingBytes { .. }
    ));

    // Any flipped bit in the contents is a CRC mismatch (or caught earlier).
    for at in HEADER_LEN..good.len() - 4 {
        let mut b = good.clone();
        b[at] ^= 0x10;
        assert!(
            matches!(
                BlobView::parse(&b).unwrap_err(),
                BlobError::CrcMismatch { .. }
            ),
            "byte {at}"
        );
    }
    // Flipped CRC.
    let mut b = good.clone();
    let n = b.len();
    b[n - 1] ^= 1;
    assert!(matches!(
        BlobView::parse(&b).unwrap_err(),
        BlobError::CrcMismatch { .. }
    ));

    // Non-finite weight (CRC resealed so the value check is reached).
    let mut b = good.clone();
    let at = HEADER_LEN + 4 * 3 + 8;
    b[at..at + 4].copy_from_slice(&f32::NAN.to_le_bytes());
    reseal(&mut b);
    assert_eq!(
        BlobView::parse(&b).unwrap_err(),
        BlobError::BadValue { offset: at }
    );
    let mut b = good.clone();
    let at = good.len() - 8; // last basis entry
    b[at..at + 4].copy_from_slice(&f32::INFINITY.to_le_bytes());
    reseal(&mut b);
    assert_eq!(
        BlobView::parse(&b).unwrap_err(),
        BlobError::BadValue { offset: at }
    );
    // Negative δ.
    let mut b = good.clone();
    b[20..24].copy_from_slice(&(-1.0f32).to_le_bytes());
    reseal(&mut b);
    assert_eq!(
        BlobView::parse(&b).unwrap_err(),
        BlobError::BadValue { offset: 20 }
    );

    // Zero-length primitive.
    let mut b = good.clone();
    b[HEADER_LEN..HEADER_LEN + 4].copy_from_slice(&0u32.to_le_bytes());
    reseal(&mut b);
    assert_eq!(
        BlobView::parse(&b).unwrap_err(),
        BlobError::BadDimension { offset: HEADER_LEN }
    );

    // Dimensions that disagree with the declared length.
    let mut b = good.clone();
    b[HEADER_LEN..HEADER_LEN + 4].copy_from_slice(&6u32.to_le_bytes());
    reseal(&mut b);
    assert!(matches!(
        BlobView::parse(&b).unwrap_err(),
        BlobError::SizeMismatch { .. }
    ));

    // Over capacity in the fixed dictionary, for each dimension.
    let mut f = Fixed::<3, 2, 16, 4>::new();
    assert_eq!(
        f.load(&good).unwrap_err(),
        BlobError::OverCapacity {
            what: Dimension::Primitives,
            value: 3,
            capacity: 2
        }
    );
    let mut f = Fixed::<3, 4, 8, 4>::new();
    assert_eq!(
        f.load(&good).unwrap_err(),
        BlobError::OverCapacity {
            what: Dimension::Length,
            value: 9,
            capacity: 8
        }
    );
    let mut f = Fixed::<2, 4, 16, 4>::new();
    assert_eq!(
        f.load(&good).unwrap_err(),
        BlobError::OverCapacity {
            what: Dimension::Channels,
            value: 3,
            capacity: 2
        }
    );
    let mut f = Fixed::<3, 4, 16, 3>::new();
    assert_eq!(
        f.load(&good).unwrap_err(),
        BlobError::OverCapacity {
            what: Dimension::RawChannels,
            value: 4,
            capacity: 3
        }
    );
    // Capacities larger than the blob's dimensions are fine.
    let mut f = Fixed::<8, 6, 32, 10>::new();
    f.load(&good).unwrap();
    assert_eq!(f.channels(), 3);
    assert_eq!(f.raw_channels(), 4);
    let host = sample(7, true);
    for p in 0..3 {
        for q in 0..host.lengths[p] {
            let expect: Vec<f32> = host
                .primitives()
                .column(p, q)
                .iter()
                .map(|&v| v as f32)
                .collect();
            assert_eq!(f.primitives().column(p, q), &expect[..]);
        }
    }
    // A failed load leaves the dictionary as it was.
    let mut f = Fixed::<3, 4, 16, 4>::new();
    f.load(&good).unwrap();
    let crc = f.crc();
    let mut bad = good.clone();
    bad[50] ^= 1;
    assert!(f.load(&bad).is_err());
    assert_eq!(f.crc(), crc);
    assert_eq!(f.primitives().count(), 3);
}

#[test]
fn random_bytes_never_panic() {
    let good = sample(9, false).to_blob().unwrap();
    let mut rng = stprim::synth::SplitMix::new(42);
    let mut f = Fixed::<3, 4, 16, 0>::new();
    for _ in 0..20_000 {
        let mut b = good.clone();
        let flips = 1 + rng.next_u64() % 4;
        for _ in 0..flips {
            let at = (rng.next_u64() % b.len() as u64) as usize;
            b[at] = rng.next_u64() as u8;
        }
        let cut = (rng.next_u64() % (b.len() as u64 + 1)) as usize;
        let _ = BlobView::parse(&b[..cut]);
        let _ = f.load(&b[..cut]);
        // Valid CRC over garbage: exercises the checks after the CRC.
        if cut >= 16 {
            let mut g = b[..cut].to_vec();
            let n = g.len() as u32;
            g[8..12].copy_from_slice(&n.to_le_bytes());
            reseal(&mut g);
            let _ = BlobView::parse(&g);
            let _ = f.load(&g);
        }
    }
}

/// Uploads `bytes` in pieces of random sizes, as a device takes a blob over
/// the serial protocol.
fn upload(
    f: &mut Fixed<3, 4, 16, 4>,
    bytes: &[u8],
    rng: &mut stprim::synth::SplitMix,
) -> Result<(), BlobError> {
    let mut up = f.begin_upload(bytes.len());
    let mut at = 0;
    while at < bytes.len() {
        let n = (1 + rng.next_u64() % 40) as usize;
        let end = (at + n).min(bytes.len());
        f.upload_chunk(&mut up, &bytes[at..end])?;
        at = end;
    }
    f.finish_upload(&up)
}

fn same_contents(a: &Fixed<3, 4, 16, 4>, b: &Fixed<3, 4, 16, 4>) {
    assert_eq!(a.crc(), b.crc());
    assert_eq!(a.primitives().lengths(), b.primitives().lengths());
    assert_eq!(a.channels(), b.channels());
    assert_eq!(a.raw_channels(), b.raw_channels());
    assert_eq!(a.delta().to_bits(), b.delta().to_bits());
    assert_eq!(a.scale().to_bits(), b.scale().to_bits());
    for p in 0..a.primitives().count() {
        for q in 0..a.primitives().length(p) {
            assert_eq!(a.primitives().column(p, q), b.primitives().column(p, q));
        }
    }
    if a.has_preprocessing() {
        let raw = [0.3f32, -1.2, 2.5, 0.0];
        let (mut ya, mut yb) = ([0.0f32; 3], [0.0f32; 3]);
        a.project(&raw, &mut ya).unwrap();
        b.project(&raw, &mut yb).unwrap();
        assert_eq!(ya, yb);
    }
}

#[test]
fn an_upload_in_pieces_equals_a_load() {
    let mut rng = stprim::synth::SplitMix::new(crate_seed(7));
    for pre in [false, true] {
        for seed in 0..5 {
            let bytes = sample(seed, pre).to_blob().unwrap();
            let mut loaded = Fixed::<3, 4, 16, 4>::new();
            loaded.load(&bytes).unwrap();
            let mut uploaded = Fixed::<3, 4, 16, 4>::new();
            // Over an older dictionary: nothing of it may remain.
            uploaded
                .load(&sample(seed + 100, !pre).to_blob().unwrap())
                .unwrap();
            upload(&mut uploaded, &bytes, &mut rng).unwrap();
            same_contents(&loaded, &uploaded);
        }
    }
}

fn crate_seed(k: u64) -> u64 {
    stprim_tests::seed_base(1)
        .wrapping_mul(0x9e37_79b9)
        .wrapping_add(k)
}

#[test]
fn an_upload_refuses_whatever_a_load_refuses() {
    let good = sample(4, true).to_blob().unwrap();
    let mut rng = stprim::synth::SplitMix::new(crate_seed(11));
    let mut refused = 0;
    for trial in 0..5_000 {
        let mut b = good.clone();
        let flips = 1 + rng.next_u64() % 3;
        for _ in 0..flips {
            let at = (rng.next_u64() % b.len() as u64) as usize;
            b[at] = rng.next_u64() as u8;
        }
        let cut = (rng.next_u64() % (b.len() as u64 + 1)) as usize;
        let mut b = b[..cut.max(b.len() * (trial % 2))].to_vec();
        // Half of them resealed, so the checks after the CRC are reached.
        if trial % 4 < 2 && b.len() >= 16 {
            let n = b.len() as u32;
            if trial % 8 < 4 {
                b[8..12].copy_from_slice(&n.to_le_bytes());
            }
            reseal(&mut b);
        }
        let mut loaded = Fixed::<3, 4, 16, 4>::new();
        let mut uploaded = Fixed::<3, 4, 16, 4>::new();
        let l = loaded.load(&b);
        let u = upload(&mut uploaded, &b, &mut rng);
        assert_eq!(
            l.is_ok(),
            u.is_ok(),
            "trial {trial}: load {l:?}, upload {u:?}"
        );
        match l {
            Ok(()) => same_contents(&loaded, &uploaded),
            Err(_) => {
                refused += 1;
                // A refused upload leaves no usable dictionary behind.
                assert_eq!(uploaded.primitives().count(), 0);
            }
        }
    }
    // Both outcomes are exercised (resealed weight edits load fine).
    assert!(refused > 2_500 && refused < 4_900, "{refused}");
}

#[test]
fn a_crc_continued_piece_by_piece_is_the_crc_of_the_whole() {
    let bytes = sample(2, true).to_blob().unwrap();
    for cut in [0, 1, 3, 4, 100, bytes.len() - 1, bytes.len()] {
        let first = stprim_core::blob::crc32_continue(0, &bytes[..cut]);
        assert_eq!(first, crc32(&bytes[..cut]));
        let whole = stprim_core::blob::crc32_continue(first, &bytes[cut..]);
        assert_eq!(whole, crc32(&bytes), "cut {cut}");
    }
}
