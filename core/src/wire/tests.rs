use super::*;

fn samples() -> [Message<'static>; 13] {
    const VALUES: [f32; 3] = [1.5, -0.0, 3.25e-7];
    [
        Message::Hello,
        Message::Reset,
        Message::Flush,
        Message::Frame {
            seq: 0xfffe_0001,
            space: Space::Raw,
            values: Values::Floats(&VALUES),
        },
        Message::SetThreshold(0.5),
        Message::DictBegin { len: 8232 },
        Message::DictChunk {
            offset: 256,
            data: &[0, 0, 1, 0, 255, 0],
        },
        Message::DictCommit,
        Message::DictBuiltin,
        Message::Info(Info {
            protocol: PROTOCOL_VERSION,
            capacity_channels: 8,
            capacity_primitives: 4,
            capacity_length: 64,
            capacity_raw: 64,
            window: 128,
            latency: 64,
            channels: 8,
            raw_channels: 62,
            primitives: 3,
            dictionary_crc: 0xdead_beef,
            threshold: 0.5,
            delta: 1.0,
        }),
        Message::Event(Event {
            seq: 7,
            primitive: 2,
            first: -40,
            centre: 0.25,
            strength: 0.75,
            observed: 0.5,
        }),
        Message::Status(Status {
            seq: 9,
            residual_norm: 0.125,
            finals: 1,
            events: 0,
            counters: DeviceCounters {
                frames: 10,
                rejected: 1,
                missing: 2,
                corrupt: 3,
                dropped: 4,
            },
        }),
        Message::Ack {
            request: Some(Kind::Flush),
            code: Code::Ok,
            detail: 0,
        },
    ]
}

fn same(a: &Message<'_>, b: &Message<'_>) -> bool {
    match (a, b) {
        (
            Message::Frame {
                seq: s1,
                space: p1,
                values: v1,
            },
            Message::Frame {
                seq: s2,
                space: p2,
                values: v2,
            },
        ) => {
            s1 == s2
                && p1 == p2
                && v1.len() == v2.len()
                && (0..v1.len()).all(|i| v1.get(i).map(f32::to_bits) == v2.get(i).map(f32::to_bits))
        }
        _ => a == b,
    }
}

#[test]
fn every_message_round_trips_through_the_decoder() {
    let mut wire = [0u8; 13 * MAX_PACKET];
    let mut n = 0;
    for m in samples() {
        n += m.encode(&mut wire[n..]).unwrap();
    }
    for chunk in [1, 2, 7, 64, wire.len()] {
        let mut dec = Decoder::new();
        let mut got = 0;
        for piece in wire[..n].chunks(chunk) {
            dec.feed(piece, |r| {
                let m = r.unwrap();
                assert!(same(&m, &samples()[got]), "{m:?}");
                got += 1;
            });
        }
        assert_eq!(got, 13);
        assert_eq!(dec.counters().corrupt, 0);
    }
}

#[test]
fn packets_never_contain_zero_between_delimiters() {
    for m in samples() {
        let mut wire = [0u8; MAX_PACKET];
        let n = m.encode(&mut wire).unwrap();
        assert!(n <= MAX_PACKET);
        assert_eq!((wire[0], wire[n - 1]), (0, 0));
        assert!(wire[1..n - 1].iter().all(|&b| b != 0));
    }
}

#[test]
fn the_longest_messages_fit_max_packet() {
    let data = [0x5au8; MAX_CHUNK];
    let values = [1.0f32; MAX_VALUES];
    let mut wire = [0u8; MAX_PACKET];
    for m in [
        Message::DictChunk {
            offset: 0,
            data: &data,
        },
        Message::Frame {
            seq: 0,
            space: Space::Raw,
            values: Values::Floats(&values),
        },
    ] {
        m.encode(&mut wire).unwrap();
    }
    let too_many = [1.0f32; MAX_VALUES + 1];
    let m = Message::Frame {
        seq: 0,
        space: Space::Dictionary,
        values: Values::Floats(&too_many),
    };
    assert_eq!(m.encode(&mut wire), Err(WireError::TooLong));
    assert_eq!(
        Message::Hello.encode(&mut wire[..4]),
        Err(WireError::BufferTooSmall)
    );
}

#[test]
fn a_flipped_bit_anywhere_is_corrupt_and_the_next_packet_survives() {
    let mut clean = [0u8; 2 * MAX_PACKET];
    let first = samples()[11].encode(&mut clean).unwrap();
    let second = Message::Hello.encode(&mut clean[first..]).unwrap();
    for at in 0..first {
        for bit in 0..8 {
            let mut wire = clean;
            wire[at] ^= 1 << bit;
            let mut dec = Decoder::new();
            let mut ok = 0;
            let mut hello = 0;
            dec.feed(&wire[..first + second], |r| {
                if let Ok(m) = r {
                    ok += 1;
                    hello += usize::from(m == Message::Hello);
                }
            });
            // CRC-32 catches every single-bit error; the leading
            // delimiter of the next packet resynchronizes.
            assert_eq!((ok, hello), (1, 1), "byte {at} bit {bit}");
        }
    }
}

#[test]
fn oversized_and_malformed_payloads_are_counted() {
    let mut dec = Decoder::new();
    let mut errors = [None; 4];
    let mut k = 0;
    let mut record = |r: Result<Message<'_>, WireError>| {
        errors[k] = r.err();
        k += 1;
    };
    // Well-framed, but longer than any payload.
    let mut long = [0u8; 410];
    let n = cobs::encode(&[0x11u8; 400], &mut long[1..]);
    dec.feed(&long[..n + 2], &mut record);
    // A well-framed payload with a valid CRC but an unknown kind.
    let mut payload = [0x7fu8, 0, 0, 0, 0];
    let crc = crc32(&payload[..1]).to_le_bytes();
    payload[1..].copy_from_slice(&crc);
    let mut wire = [0u8; 16];
    let n = cobs::encode(&payload, &mut wire[1..]);
    dec.feed(&wire[..n + 2], &mut record);
    // A HELLO with a stray body byte.
    let mut payload = [Kind::Hello as u8, 9, 0, 0, 0, 0];
    let crc = crc32(&payload[..2]).to_le_bytes();
    payload[2..].copy_from_slice(&crc);
    let n = cobs::encode(&payload, &mut wire[1..]);
    wire[n + 1] = 0;
    dec.feed(&wire[..n + 2], &mut record);
    // Too short to hold a CRC.
    dec.feed(&[0, 2, 1, 0], &mut record);
    assert_eq!(
        errors,
        [
            Some(WireError::Oversized),
            Some(WireError::UnknownKind(0x7f)),
            Some(WireError::BadLength {
                kind: Kind::Hello as u8
            }),
            Some(WireError::Short),
        ]
    );
    assert_eq!(dec.counters().corrupt, 4);
    assert!(dec.counters().dropped > 0);
}

#[test]
fn every_ack_code_round_trips_and_an_unknown_one_is_corrupt() {
    let mut out = [0u8; MAX_PACKET];
    for byte in 0..=255u8 {
        match Code::from_byte(byte) {
            Some(code) => {
                assert_eq!(code as u8, byte);
                let m = Message::Ack {
                    request: Some(Kind::Frame),
                    code,
                    detail: 7,
                };
                let n = m.encode(&mut out).unwrap();
                let mut got = None;
                Decoder::new().feed(&out[..n], |r| got = Some(r.map(|m| m.detach())));
                assert_eq!(got, Some(Ok(Some(m))), "{code:?}");
            }
            None => {
                assert!(byte > 8, "{byte}");
                let mut payload = [
                    Kind::Ack as u8,
                    Kind::Frame as u8,
                    byte,
                    7,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                ];
                let crc = crc32(&payload[..7]).to_le_bytes();
                payload[7..].copy_from_slice(&crc);
                assert_eq!(Message::parse(&payload), Err(WireError::UnknownCode(byte)));
            }
        }
    }
}

#[test]
fn every_kind_byte_round_trips_and_an_unknown_one_is_corrupt() {
    let mut defined = 0;
    for byte in 0..=255u8 {
        // An ack naming the byte as the request it answers: the one place a
        // kind is carried in a body as well as in the first byte.
        let mut payload = [
            Kind::Ack as u8,
            byte,
            Code::Ok as u8,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
        ];
        let crc = crc32(&payload[..7]).to_le_bytes();
        payload[7..].copy_from_slice(&crc);
        let parsed = Message::parse(&payload);
        match Kind::from_byte(byte) {
            Some(kind) => {
                defined += 1;
                assert_eq!(kind as u8, byte);
                assert!(matches!(
                    parsed,
                    Ok(Message::Ack { request: Some(k), .. }) if k == kind
                ));
            }
            None if byte == 0 => {
                assert!(matches!(parsed, Ok(Message::Ack { request: None, .. })));
            }
            None => {
                assert_eq!(parsed, Err(WireError::UnknownKind(byte)));
                // As the first byte, too.
                let mut alone = [byte, 0, 0, 0, 0];
                let crc = crc32(&alone[..1]).to_le_bytes();
                alone[1..].copy_from_slice(&crc);
                assert_eq!(Message::parse(&alone), Err(WireError::UnknownKind(byte)));
            }
        }
    }
    assert_eq!(defined, 13);
}
