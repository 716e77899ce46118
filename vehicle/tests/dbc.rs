//! The codec against the specification: `vehicle/dbw.dbc` parsed by the `can-dbc` crate.
//! Layouts are compared field by field, then frames go both ways between l2d's codec and a
//! generic decoder/encoder driven only by the parsed DBC.

use can_dbc::{ByteOrder, Dbc, MessageId, NumericValue, ValueType};
use l2d_vehicle::can::CanFrame;
use l2d_vehicle::can::protocol::{
    self, CarReason, DecodeErrorKind, Decoder, MESSAGES, Message, Node, StopReason, SysState,
};
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;

fn dbc() -> Dbc {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/dbw.dbc")).unwrap();
    assert_eq!(text, protocol::DBC, "the codec embeds the shipped dbw.dbc");
    Dbc::try_from(text.as_str()).expect("can-dbc parses dbw.dbc")
}

fn num(v: &NumericValue) -> f64 {
    match *v {
        NumericValue::Uint(u) => u as f64,
        NumericValue::Int(i) => i as f64,
        NumericValue::Double(d) => d,
    }
}

/// Generic raw extraction from a DBC signal (Intel or Motorola), sign-extended.
fn raw_of(sig: &can_dbc::Signal, data: &[u8; 8]) -> i64 {
    let mut raw: u64 = 0;
    match sig.byte_order {
        ByteOrder::LittleEndian => {
            for i in 0..sig.size {
                let pos = sig.start_bit + i;
                let bit = (data[(pos / 8) as usize] >> (pos % 8)) & 1;
                raw |= u64::from(bit) << i;
            }
        }
        ByteOrder::BigEndian => {
            let mut pos = sig.start_bit;
            for _ in 0..sig.size {
                let bit = (data[(pos / 8) as usize] >> (pos % 8)) & 1;
                raw = raw << 1 | u64::from(bit);
                pos = if pos.is_multiple_of(8) {
                    pos + 15
                } else {
                    pos - 1
                };
            }
        }
    }
    if sig.value_type == ValueType::Signed && raw & (1 << (sig.size - 1)) != 0 {
        raw as i64 - (1i64 << sig.size)
    } else {
        raw as i64
    }
}

/// Generic raw insertion (Intel only: the generic encoder refuses anything else).
fn put_raw(sig: &can_dbc::Signal, data: &mut [u8; 8], raw: i64) {
    assert_eq!(sig.byte_order, ByteOrder::LittleEndian);
    let raw = raw as u64;
    for i in 0..sig.size {
        let pos = sig.start_bit + i;
        let byte = &mut data[(pos / 8) as usize];
        if raw >> i & 1 == 1 {
            *byte |= 1 << (pos % 8);
        } else {
            *byte &= !(1 << (pos % 8));
        }
    }
}

/// CRC-8/SAE-J1850 as the DBC's comment describes it, written independently of the codec.
fn documented_checksum(id: u32, data: &[u8; 8]) -> u8 {
    let mut bytes = vec![id as u8, (id >> 8) as u8];
    bytes.extend_from_slice(&data[..7]);
    let mut crc: u8 = 0xFF;
    for b in bytes {
        crc ^= b;
        for _ in 0..8 {
            crc = if crc & 0x80 != 0 {
                (crc << 1) ^ 0x1D
            } else {
                crc << 1
            };
        }
    }
    !crc
}

fn std_id(m: &can_dbc::Message) -> u32 {
    match m.id {
        MessageId::Standard(id) => u32::from(id),
        MessageId::Extended(_) => panic!("{}: the protocol uses 11-bit ids", m.name),
    }
}

#[test]
fn the_codec_layouts_are_the_dbcs() {
    let dbc = dbc();
    let nodes: Vec<&str> = dbc.nodes.iter().map(|n| n.0.as_str()).collect();
    assert_eq!(nodes, ["L2D", "DBW"]);
    assert_eq!(dbc.messages.len(), MESSAGES.len());
    for spec in &MESSAGES {
        let m = dbc
            .messages
            .iter()
            .find(|m| std_id(m) == u32::from(spec.id))
            .unwrap_or_else(|| panic!("{} (0x{:03X}) is not in the DBC", spec.name, spec.id));
        assert_eq!(m.name, spec.name);
        assert_eq!(m.size, u64::from(protocol::FRAME_LEN), "{} DLC", spec.name);
        assert_eq!(m.transmitter.as_deref(), Some(spec.sender.dbc_name()));
        let cycle = dbc.message_attribute(m.id, "GenMsgCycleTime");
        assert!(
            matches!(cycle, Some(can_dbc::AttributeValue::Uint(c)) if *c == u64::from(spec.cycle_ms))
                || matches!(cycle, Some(can_dbc::AttributeValue::Int(c)) if *c == i64::from(spec.cycle_ms)),
            "{} cycle time {cycle:?}",
            spec.name
        );
        assert!(
            dbc.message_comment(m.id).is_some(),
            "{} has a comment",
            spec.name
        );
        assert_eq!(m.signals.len(), spec.signals.len(), "{} signals", spec.name);
        let receiver = match spec.sender {
            Node::L2d => "DBW",
            Node::Dbw => "L2D",
        };
        for (s, d) in spec.signals.iter().zip(&m.signals) {
            let at = format!("{}.{}", spec.name, s.name);
            assert_eq!(d.name, s.name, "{at}");
            assert_eq!(d.start_bit, u64::from(s.start), "{at} start bit");
            assert_eq!(d.size, u64::from(s.len), "{at} length");
            assert_eq!(d.byte_order, ByteOrder::LittleEndian, "{at} byte order");
            assert_eq!(
                d.value_type == ValueType::Signed,
                s.signed,
                "{at} signedness"
            );
            assert_eq!(d.factor, s.factor, "{at} factor");
            assert_eq!(d.offset, s.offset, "{at} offset");
            assert_eq!(num(&d.min), s.min, "{at} min");
            assert_eq!(num(&d.max), s.max, "{at} max");
            assert_eq!(d.unit, s.unit, "{at} unit");
            assert_eq!(d.receivers, [receiver], "{at} receivers");
            assert!(
                dbc.signal_comment(m.id, &d.name).is_some(),
                "{at} has a comment"
            );
        }
    }
}

#[test]
fn the_value_tables_are_the_codecs_enumerations() {
    let dbc = dbc();
    let table = |id: u16, sig: &str| -> Vec<(i64, String)> {
        dbc.value_descriptions_for_signal(MessageId::Standard(id), sig)
            .unwrap_or_else(|| panic!("no VAL_ table for {sig}"))
            .iter()
            .map(|v| (v.id, v.description.clone()))
            .collect()
    };
    let reasons: Vec<(i64, String)> = (0..9)
        .map(|v| {
            let r = [
                CarReason::None,
                CarReason::Brake,
                CarReason::Throttle,
                CarReason::SteeringOverride,
                CarReason::ModeSwitch,
                CarReason::EmergencyStop,
                CarReason::CommandTimeout,
                CarReason::Requested,
                CarReason::Fault,
            ][v];
            assert_eq!(r as i64, v as i64);
            (v as i64, r.dbc_name().to_string())
        })
        .collect();
    assert_eq!(table(0x090, "DisengageReason"), reasons);
    let states: Vec<(i64, String)> = [
        SysState::Off,
        SysState::Ready,
        SysState::Driving,
        SysState::Stopping,
    ]
    .iter()
    .map(|s| (*s as i64, s.dbc_name().to_string()))
    .collect();
    assert_eq!(table(0x0A2, "SysState"), states);
    let stops: Vec<(i64, String)> = [
        StopReason::None,
        StopReason::EpisodeEnd,
        StopReason::PolicyStale,
        StopReason::TelemetryStale,
        StopReason::CameraStale,
        StopReason::InvalidAction,
        StopReason::SensorImplausible,
        StopReason::LinkFault,
    ]
    .iter()
    .map(|s| (*s as i64, s.dbc_name().to_string()))
    .collect();
    assert_eq!(table(0x0A2, "StopReason"), stops);
    assert_eq!(
        table(0x090, "Engaged"),
        [(0, "DISENGAGED".into()), (1, "ENGAGED".into())]
    );
    // Every enumerated signal's DBC range is exactly its table.
    for m in &dbc.messages {
        for s in &m.signals {
            if let Some(t) = dbc.value_descriptions_for_signal(m.id, &s.name) {
                let max = t.iter().map(|v| v.id).max().unwrap();
                assert_eq!(num(&s.max), max as f64, "{}.{}", m.name, s.name);
            }
        }
    }
}

/// A random valid physical value of a DBC signal, on its grid.
fn random_value(rng: &mut Pcg64Mcg, dbc: &Dbc, m: &can_dbc::Message, s: &can_dbc::Signal) -> f64 {
    if let Some(t) = dbc.value_descriptions_for_signal(m.id, &s.name) {
        return t[rng.random_range(0..t.len())].id as f64;
    }
    let (lo, hi) = (
        ((num(&s.min) - s.offset) / s.factor).round() as i64,
        ((num(&s.max) - s.offset) / s.factor).round() as i64,
    );
    rng.random_range(lo..=hi) as f64 * s.factor + s.offset
}

/// The codec's message from the generic decoder's physical values.
fn message_of(id: u16, v: &[f64]) -> Message {
    use protocol::*;
    let e = |x: f64| x as u8;
    match id {
        ids::DBW_STATE => Message::DbwState(DbwState {
            engaged: v[0] == 1.0,
            ready: v[1] == 1.0,
            reason: [
                CarReason::None,
                CarReason::Brake,
                CarReason::Throttle,
                CarReason::SteeringOverride,
                CarReason::ModeSwitch,
                CarReason::EmergencyStop,
                CarReason::CommandTimeout,
                CarReason::Requested,
                CarReason::Fault,
            ][e(v[2]) as usize],
        }),
        ids::STEER_CMD => Message::SteerCmd(SteerCmd {
            angle_deg: v[0] as f32,
        }),
        ids::PEDAL_CMD => Message::PedalCmd(PedalCmd {
            throttle_pct: v[0] as f32,
            brake_pct: v[1] as f32,
        }),
        ids::L2D_HEARTBEAT => Message::Heartbeat(Heartbeat {
            state: [
                SysState::Off,
                SysState::Ready,
                SysState::Driving,
                SysState::Stopping,
            ][e(v[0]) as usize],
            stop_reason: [
                StopReason::None,
                StopReason::EpisodeEnd,
                StopReason::PolicyStale,
                StopReason::TelemetryStale,
                StopReason::CameraStale,
                StopReason::InvalidAction,
                StopReason::SensorImplausible,
                StopReason::LinkFault,
            ][e(v[1]) as usize],
        }),
        ids::WHEEL_SPEED => Message::WheelSpeed(WheelSpeed {
            rear_left_kmh: v[0] as f32,
            rear_right_kmh: v[1] as f32,
        }),
        ids::STEER_REPORT => Message::SteerReport(SteerReport {
            angle_deg: v[0] as f32,
        }),
        _ => unreachable!(),
    }
}

fn receiver_of(m: &can_dbc::Message) -> Node {
    if m.transmitter.as_deref() == Some("L2D") {
        Node::Dbw
    } else {
        Node::L2d
    }
}

#[test]
fn frames_go_both_ways_between_the_codec_and_a_generic_dbc_decoder() {
    let dbc = dbc();
    let mut rng = Pcg64Mcg::seed_from_u64(5);
    for m in &dbc.messages {
        let id = std_id(m) as u16;
        let payload: Vec<&can_dbc::Signal> = m
            .signals
            .iter()
            .filter(|s| s.name != "Counter" && s.name != "Checksum")
            .collect();
        let counter_sig = m.signals.iter().find(|s| s.name == "Counter").unwrap();
        let checksum_sig = m.signals.iter().find(|s| s.name == "Checksum").unwrap();
        let mut decoder = Decoder::new(receiver_of(m));
        for n in 0..500u32 {
            let counter = (n % 16) as u8;
            // DBC → codec: a generic encoder builds the frame, the codec decodes it.
            let mut values: Vec<f64> = payload
                .iter()
                .map(|s| random_value(&mut rng, &dbc, m, s))
                .collect();
            if id == protocol::ids::DBW_STATE && values[0] == 1.0 {
                values[2] = 0.0; // engaged: no disengagement reason
            }
            let mut data = [0u8; 8];
            for (s, v) in payload.iter().zip(&values) {
                put_raw(s, &mut data, ((v - s.offset) / s.factor).round() as i64);
            }
            put_raw(counter_sig, &mut data, i64::from(counter));
            let sum = documented_checksum(u32::from(id), &data);
            put_raw(checksum_sig, &mut data, i64::from(sum));
            let frame = CanFrame::new(id, &data);
            let dec = decoder
                .decode(&frame)
                .unwrap_or_else(|e| panic!("{}: the codec refuses a DBC frame: {e}", m.name));
            assert_eq!(dec.counter, counter);
            for ((s, want), got) in payload.iter().zip(&values).zip(dec.msg.values()) {
                assert!(
                    (want - got).abs() < s.factor * 0.01,
                    "{}.{}: DBC {want}, codec {got}",
                    m.name,
                    s.name
                );
            }
            // Codec → DBC: the codec encodes the message, the generic decoder reads it.
            let msg = message_of(id, &values);
            let f = protocol::encode(&msg, counter).unwrap();
            assert_eq!(f, frame, "{}: both encoders give the same bytes", m.name);
            assert_eq!(u64::from(f.len), m.size);
            for (s, want) in payload.iter().zip(&values) {
                let got = raw_of(s, &f.data) as f64 * s.factor + s.offset;
                assert!(
                    (want - got).abs() < s.factor * 0.01,
                    "{}.{}",
                    m.name,
                    s.name
                );
            }
            assert_eq!(raw_of(counter_sig, &f.data), i64::from(counter));
            assert_eq!(
                raw_of(checksum_sig, &f.data),
                i64::from(documented_checksum(u32::from(id), &f.data))
            );
        }
        assert_eq!(decoder.stats().total(), 0);
    }
}

#[test]
fn the_codec_refuses_exactly_the_values_outside_the_dbc_ranges() {
    let dbc = dbc();
    for m in &dbc.messages {
        let id = std_id(m) as u16;
        for s in m
            .signals
            .iter()
            .filter(|s| s.name != "Counter" && s.name != "Checksum")
        {
            let lo = ((num(&s.min) - s.offset) / s.factor).round() as i64;
            let hi = ((num(&s.max) - s.offset) / s.factor).round() as i64;
            let (rmin, rmax) = if s.value_type == ValueType::Signed {
                (-(1i64 << (s.size - 1)), (1i64 << (s.size - 1)) - 1)
            } else {
                (0, (1i64 << s.size) - 1)
            };
            for (raw, inside) in [(lo, true), (hi, true), (lo - 1, false), (hi + 1, false)] {
                if raw < rmin || raw > rmax {
                    continue; // not representable in the signal's bits
                }
                let mut data = [0u8; 8];
                put_raw(s, &mut data, raw);
                data[7] = documented_checksum(u32::from(id), &data);
                let r = protocol::parse(&CanFrame::new(id, &data));
                let at = format!("{}.{} raw {raw}", m.name, s.name);
                if inside {
                    assert!(r.is_ok(), "{at}: {r:?}");
                } else {
                    assert_eq!(r.unwrap_err().kind, DecodeErrorKind::OutOfRange, "{at}");
                }
            }
        }
    }
}
