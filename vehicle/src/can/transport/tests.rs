//! The transports' tests: the in-process bus and its injected faults, SocketCAN's errors,
//! the candump log.

use super::*;

#[test]
fn the_sim_bus_delivers_in_order_to_the_other_end_only() {
    let (mut a, mut b) = SimBus::pair("sim");
    a.send(&CanFrame::new(1, &[1])).unwrap();
    a.send(&CanFrame::new(2, &[2])).unwrap();
    b.send(&CanFrame::new(3, &[3])).unwrap();
    assert_eq!(b.try_recv().unwrap().unwrap().id, 1);
    assert_eq!(b.try_recv().unwrap().unwrap().id, 2);
    assert_eq!(b.try_recv().unwrap(), None);
    assert_eq!(a.try_recv().unwrap().unwrap().id, 3);
    b.set_muted(true);
    b.send(&CanFrame::new(4, &[])).unwrap();
    assert_eq!(a.try_recv().unwrap(), None);
}

/// The real socketcan code path on an interface that does not exist: fails at once,
/// naming the interface and what to check. (On this machine the kernel has no CAN
/// support at all; `lo` exercises that path.)
#[test]
fn a_missing_interface_fails_fast_naming_it() {
    let start = std::time::Instant::now();
    let e = SocketCan::open("l2dnocan7").unwrap_err().to_string();
    assert!(e.contains("CAN interface l2dnocan7"), "{e}");
    assert!(e.contains("ip link show l2dnocan7"), "{e}");
    assert!(e.contains("modprobe can_raw"), "{e}");
    assert!(e.contains("bitrate 500000"), "{e}");
    let e = SocketCan::open("lo").unwrap_err().to_string();
    assert!(e.contains("CAN interface lo"), "{e}");
    assert!(e.contains("ip link show lo"), "{e}");
    assert!(start.elapsed() < std::time::Duration::from_secs(5));
}

/// The kernel's error frames (the real socket asks for them with CAN_RAW_ERR_FILTER)
/// become link faults; a restart or a return to error active clears them.
#[test]
fn error_frames_become_link_faults() {
    let fault = |id: u32, data: [u8; 8]| {
        let f = socketcan::CanErrorFrame::new_error(id, &data).unwrap();
        link_fault_of(&socketcan::CanError::from(f))
    };
    // CAN_ERR_BUSOFF (0x40).
    assert_eq!(fault(0x40, [0; 8]), (Some(LinkFault::BusOff), false));
    // CAN_ERR_ACK (0x20).
    assert_eq!(fault(0x20, [0; 8]), (Some(LinkFault::NoAck), false));
    // CAN_ERR_CRTL (0x04), RX passive (0x10) and TX passive (0x20) in data[1].
    assert_eq!(
        fault(0x04, [0, 0x10, 0, 0, 0, 0, 0, 0]),
        (Some(LinkFault::ErrorPassive), false)
    );
    assert_eq!(
        fault(0x04, [0, 0x20, 0, 0, 0, 0, 0, 0]),
        (Some(LinkFault::ErrorPassive), false)
    );
    // Bus off with the controller's warning: bus off wins.
    assert_eq!(
        fault(0x44, [0, 0x20, 0, 0, 0, 0, 0, 0]).0,
        Some(LinkFault::BusOff)
    );
    // CAN_ERR_RESTARTED (0x100), and back to error active (0x40 in data[1]).
    assert_eq!(fault(0x100, [0; 8]), (None, true));
    assert_eq!(fault(0x04, [0, 0x40, 0, 0, 0, 0, 0, 0]), (None, true));
    // A lost arbitration is no fault of the link.
    assert_eq!(fault(0x02, [3, 0, 0, 0, 0, 0, 0, 0]), (None, false));
}

/// The in-process bus's injected faults: delay holds frames back, bus off fails sends and
/// receives nothing, a frozen counter and a bad checksum keep the frame otherwise.
#[test]
fn injected_link_faults_shape_what_arrives() {
    use crate::can::protocol::{Message, Sequencer, SteerCmd, checksum};
    let clock = Arc::new(crate::clock::SimClock::new(0.0));
    let (mut a, mut b) = SimBus::pair_with_clock("sim", Some(clock.clone() as SharedClock));
    let mut seq = Sequencer::new();
    let frame = |seq: &mut Sequencer| {
        seq.encode(&Message::SteerCmd(SteerCmd { angle_deg: 1.0 }))
            .unwrap()
    };
    a.set_faults(LinkFaults {
        delay: Duration::from_millis(30),
        ..Default::default()
    });
    a.send(&frame(&mut seq)).unwrap();
    clock.advance(Duration::from_millis(20));
    assert_eq!(b.try_recv_stamped().unwrap(), None);
    clock.advance(Duration::from_millis(10));
    let (_, at) = b.try_recv_stamped().unwrap().unwrap();
    assert_eq!(
        at,
        Some(Duration::from_millis(30)),
        "stamped at its arrival"
    );
    a.set_faults(LinkFaults {
        freeze_counter_ids: vec![0x0A0],
        ..Default::default()
    });
    for _ in 0..3 {
        a.send(&frame(&mut seq)).unwrap();
        let f = b.try_recv().unwrap().unwrap();
        assert_eq!(f.data[6] & 0x0F, 0);
        assert_eq!(f.data[7], checksum(0x0A0, &f.data));
    }
    a.set_faults(LinkFaults {
        bad_crc_ids: vec![0x0A0],
        ..Default::default()
    });
    a.send(&frame(&mut seq)).unwrap();
    let f = b.try_recv().unwrap().unwrap();
    assert_ne!(f.data[7], checksum(0x0A0, &f.data));
    a.set_faults(LinkFaults {
        bus_off: true,
        ..Default::default()
    });
    assert!(a.send(&frame(&mut seq)).is_err());
    assert_eq!(a.link_fault(), Some(LinkFault::BusOff));
    b.send(&frame(&mut seq)).unwrap();
    assert_eq!(
        a.try_recv().unwrap(),
        None,
        "a bus-off node receives nothing"
    );
    a.set_faults(LinkFaults {
        duplicate: true,
        ..Default::default()
    });
    a.send(&frame(&mut seq)).unwrap();
    assert!(b.try_recv().unwrap().is_some() && b.try_recv().unwrap().is_some());
    assert_eq!(b.try_recv().unwrap(), None);
}

#[test]
fn open_errors_explain_the_kernel_error() {
    let e = open_error_message("can0", &io::Error::from_raw_os_error(97));
    assert!(e.contains("no SocketCAN support"), "{e}");
    assert!(e.contains("Address family not supported"), "{e}");
    let e = open_error_message("can0", &io::Error::from_raw_os_error(19));
    assert!(e.contains("no network interface can0"), "{e}");
    assert!(e.contains("No such device"), "{e}");
}

#[test]
fn logged_transports_write_both_directions() {
    let dir = std::env::temp_dir().join(format!("l2d-logged-{}", std::process::id()));
    let path = dir.join("bus.log");
    let clock = Arc::new(crate::clock::SimClock::new(1_700_000_000.0));
    let (a, mut b) = SimBus::pair("sim");
    {
        let mut l = Logged::new(a, Some(&path), clock.clone()).unwrap();
        l.send(&CanFrame::new(0x0A0, &[1, 2])).unwrap();
        clock.advance(std::time::Duration::from_millis(10));
        b.send(&CanFrame::new(0x0B0, &[3])).unwrap();
        assert!(l.try_recv().unwrap().is_some());
    }
    let text = std::fs::read_to_string(&path).unwrap();
    assert_eq!(
        text,
        "(1700000000.000000) sim 0A0#0102\n(1700000000.010000) sim 0B0#03\n"
    );
    std::fs::remove_dir_all(&dir).ok();
}
