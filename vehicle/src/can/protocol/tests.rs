//! The codec's unit and property tests.

use super::*;
use crate::can::frame::CanFrame;
use proptest::prelude::*;

fn wheel(kmh: f32) -> Message {
    Message::WheelSpeed(WheelSpeed {
        rear_left_kmh: kmh,
        rear_right_kmh: kmh,
    })
}

#[test]
fn crc8_matches_the_sae_j1850_check_value() {
    assert_eq!(crc8_j1850(b"123456789"), 0x4B);
}

#[test]
fn a_known_frame_has_the_documented_bytes() {
    // 5.00 km/h = raw 500 = 0x01F4 on both wheels, counter 3.
    let f = encode(&wheel(5.0), 3).unwrap();
    assert_eq!(f.id, 0x0B0);
    assert_eq!(&f.data[..7], &[0xF4, 0x01, 0xF4, 0x01, 0, 0, 3]);
    assert_eq!(f.data[7], checksum(0x0B0, &f.data));
    // Signed steering: -1.00° is raw -100 = 0xFF9C.
    let f = encode(&Message::SteerCmd(SteerCmd { angle_deg: -1.0 }), 0).unwrap();
    assert_eq!(&f.data[..2], &[0x9C, 0xFF]);
}

#[test]
fn encoding_saturates_and_refuses_nan() {
    let f = encode(&wheel(500.0), 0).unwrap();
    let d = parse(&f).unwrap();
    assert_eq!(d.msg, wheel(200.0));
    let e = encode(
        &Message::PedalCmd(PedalCmd {
            throttle_pct: f32::NAN,
            brake_pct: 0.0,
        }),
        0,
    )
    .unwrap_err();
    assert!(e.to_string().contains("PEDAL_CMD.ThrottleCmd"), "{e}");
}

fn decoder_errors(frames: &[CanFrame]) -> (DecodeStats, usize) {
    let mut d = Decoder::new(Node::L2d);
    let ok = frames.iter().filter(|f| d.decode(f).is_ok()).count();
    (*d.stats(), ok)
}

#[test]
fn every_kind_of_bad_frame_is_refused_and_counted() {
    use DecodeErrorKind::*;
    let good = |c| encode(&wheel(7.5), c).unwrap();
    let resum = |mut f: CanFrame| {
        f.data[7] = checksum(f.id as u16, &f.data);
        f
    };
    let mut short = good(1);
    short.len = 7;
    let mut bad_sum = good(1);
    bad_sum.data[7] ^= 0x01;
    let mut reserved = good(1);
    reserved.data[4] = 0x80;
    // 250 km/h: beyond the DBC's 200 km/h.
    let mut out_of_range = good(2);
    out_of_range.data[0..2].copy_from_slice(&25_000u16.to_le_bytes());
    // DisengageReason 9 is not in the VAL_ table.
    let mut bad_enum = encode(&Message::DbwState(DbwState::default()), 0).unwrap();
    bad_enum.data[1] = 9;
    // Engaged, yet with a disengagement reason (BRAKE).
    let mut engaged_with_reason = encode(&Message::DbwState(DbwState::default()), 1).unwrap();
    engaged_with_reason.data[0] = 1;
    engaged_with_reason.data[1] = 1;
    let unknown = CanFrame::new(0x123, &[0; 8]);
    let own_command = encode(&Message::SteerCmd(SteerCmd::default()), 0).unwrap();
    let remote = CanFrame {
        remote: true,
        ..CanFrame::new(0x0B0, &[])
    };
    let frames = [
        good(0),
        short,   // refused before its counter is looked at
        bad_sum, // likewise
        resum(reserved),
        resum(out_of_range),
        good(4), // counter 3 skipped
        good(4), // repeated
        good(5),
        resum(bad_enum),
        resum(engaged_with_reason),
        unknown,
        own_command,
        remote,
    ];
    let (stats, ok) = decoder_errors(&frames);
    assert_eq!(ok, 2, "{stats}");
    assert_eq!(stats.get(WrongLength), 1);
    assert_eq!(stats.get(BadChecksum), 1);
    assert_eq!(stats.get(Malformed), 2);
    assert_eq!(stats.get(OutOfRange), 3);
    assert_eq!(stats.get(BadCounter), 2);
    assert_eq!(stats.get(UnknownId), 2);
    assert_eq!(stats.total(), 11);
    assert!(stats.to_string().contains("2 bad_counter"), "{stats}");
}

#[test]
fn errors_name_the_message_and_signal() {
    let mut f = encode(&wheel(1.0), 0).unwrap();
    f.data[2..4].copy_from_slice(&30_000u16.to_le_bytes());
    f.data[7] = checksum(0x0B0, &f.data);
    let e = parse(&f).unwrap_err();
    assert_eq!(e.kind, DecodeErrorKind::OutOfRange);
    assert!(
        e.to_string().contains("WHEEL_SPEED.WheelSpeedRR = 300"),
        "{e}"
    );
    f.data[7] ^= 0xFF;
    let e = parse(&f).unwrap_err();
    assert!(e.to_string().contains("WHEEL_SPEED: checksum"), "{e}");
}

#[test]
fn the_counter_wraps_and_resync_forgets_it() {
    let mut seq = Sequencer::new();
    let mut d = Decoder::new(Node::Dbw);
    let hb = Message::Heartbeat(Heartbeat::default());
    for _ in 0..40 {
        d.decode(&seq.encode(&hb).unwrap()).unwrap();
    }
    assert_eq!(d.stats().total(), 0);
    let late = encode(&hb, 0).unwrap();
    assert_eq!(
        d.decode(&late).unwrap_err().kind,
        DecodeErrorKind::BadCounter
    );
    d.resync();
    assert!(d.decode(&encode(&hb, 9).unwrap()).is_ok());
}

fn any_message() -> impl Strategy<Value = Message> {
    let reason = (0u8..9).prop_map(|v| CarReason::from_raw(i64::from(v)).unwrap());
    prop_oneof![
        (any::<bool>(), any::<bool>(), reason).prop_map(|(e, r, reason)| {
            Message::DbwState(DbwState {
                engaged: e,
                ready: r,
                reason: if e { CarReason::None } else { reason },
            })
        }),
        (-45.0f32..45.0).prop_map(|a| Message::SteerCmd(SteerCmd { angle_deg: a })),
        (-5.0f32..105.0, -5.0f32..105.0).prop_map(|(t, b)| Message::PedalCmd(PedalCmd {
            throttle_pct: t,
            brake_pct: b
        })),
        (0usize..4, 0usize..8).prop_map(|(s, r)| Message::Heartbeat(Heartbeat {
            state: SysState::ALL[s],
            stop_reason: StopReason::ALL[r],
        })),
        (0.0f32..210.0, 0.0f32..210.0).prop_map(|(l, r)| Message::WheelSpeed(WheelSpeed {
            rear_left_kmh: l,
            rear_right_kmh: r
        })),
        (-45.0f32..45.0).prop_map(|a| Message::SteerReport(SteerReport { angle_deg: a })),
    ]
}

/// Frames near the protocol: its ids (and a few others), any length, any bytes, and
/// sometimes a corrected checksum so the later checks are reached too.
fn any_frame() -> impl Strategy<Value = CanFrame> {
    let id = prop_oneof![
        4 => proptest::sample::select(MESSAGES.iter().map(|m| u32::from(m.id)).collect::<Vec<_>>()),
        1 => 0u32..0x800,
    ];
    (
        id,
        any::<bool>(),
        any::<bool>(),
        0u8..=8,
        any::<[u8; 8]>(),
        any::<bool>(),
    )
        .prop_map(|(id, extended, remote, len, mut data, fix)| {
            let len = if fix { 8 } else { len };
            for b in data.iter_mut().skip(usize::from(len)) {
                *b = 0;
            }
            if fix && let Some((_, s)) = spec(id as u16) {
                let clean = u64::from_le_bytes(data) & !s.reserved_mask();
                data = clean.to_le_bytes();
            }
            if fix {
                data[7] = checksum(id as u16, &data);
            }
            CanFrame {
                id,
                extended: extended && !fix,
                remote: remote && !fix,
                len,
                data,
            }
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(10_000))]

    /// Whatever arrives, the decoder never panics, and anything it accepts re-encodes to
    /// exactly the same frame.
    #[test]
    fn accepted_frames_reencode_to_the_same_bytes(frames in proptest::collection::vec(any_frame(), 1..40)) {
        for receiver in [Node::L2d, Node::Dbw] {
            let mut d = Decoder::new(receiver);
            let mut refused = 0;
            for f in &frames {
                match d.decode(f) {
                    Ok(dec) => {
                        prop_assert_eq!(encode(&dec.msg, dec.counter).unwrap(), *f);
                        prop_assert!(dec.msg.spec().sender != receiver);
                    }
                    Err(_) => refused += 1,
                }
            }
            prop_assert_eq!(d.stats().total(), refused);
        }
    }

    /// Every message encodes to a frame the decoder accepts, values quantised to the
    /// signal's step and saturated to its range.
    #[test]
    fn encoded_messages_decode_to_their_quantised_values(msgs in proptest::collection::vec(any_message(), 1..30)) {
        let mut seq = Sequencer::new();
        let mut l2d = Decoder::new(Node::L2d);
        let mut dbw = Decoder::new(Node::Dbw);
        for m in &msgs {
            let f = seq.encode(m).unwrap();
            let d = if m.spec().sender == Node::Dbw { &mut l2d } else { &mut dbw };
            let dec = d.decode(&f).unwrap();
            for ((s, want), got) in m.spec().payload_signals().iter().zip(m.values()).zip(dec.msg.values()) {
                let want = want.clamp(s.min, s.max);
                prop_assert!((want - got).abs() <= s.factor / 2.0 + 1e-4, "{} {} vs {}", s.name, want, got);
            }
        }
    }
}
