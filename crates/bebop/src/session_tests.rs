//! Session tests on a simulated clock: every `now` is chosen by the test.

use super::*;
use proptest::prelude::*;

const MS: Duration = Duration::from_millis(1);

fn startup() -> Startup {
    Startup {
        date: "2026-12-13".into(),
        time: "T200000+0000".into(),
    }
}

fn session() -> Session {
    Session::new(&SessionConfig::default(), &startup(), Duration::ZERO).unwrap()
}

/// Every frame of the datagrams `poll` returned.
fn sent(datagrams: &[Vec<u8>]) -> Vec<Frame> {
    datagrams
        .iter()
        .flat_map(|d| frames(d).map(|f| f.unwrap()))
        .collect()
}

fn commands(frames: &[Frame]) -> Vec<Command> {
    frames
        .iter()
        .filter(|f| f.buffer_id >= 10 && f.frame_type != FrameType::Ack)
        .map(|f| Command::decode(&f.payload).unwrap())
        .collect()
}

fn pcmds(frames: &[Frame]) -> Vec<Pcmd> {
    commands(frames)
        .into_iter()
        .filter_map(|c| match c {
            Command::Pcmd(p) => Some(p),
            _ => None,
        })
        .collect()
}

fn ack(buffer_id: u8, seq: u8) -> Vec<u8> {
    Frame {
        frame_type: FrameType::Ack,
        buffer_id: buffer_id + buffer::ACK_OFFSET,
        seq: 0,
        payload: vec![seq],
    }
    .encode()
    .unwrap()
}

fn event(event: &Event, seq: u8) -> Vec<u8> {
    event.to_frame(seq).unwrap().encode().unwrap()
}

/// The drone's 5 Hz battery stream, enough to keep the watchdog fed.
fn keepalive(s: &mut Session, now: Duration, seq: u8) {
    s.on_datagram(
        now,
        &event(&Event::BatteryStateChanged { percent: 80 }, seq),
    );
}

#[test]
fn startup_sends_date_time_settings_states_in_order_one_at_a_time() {
    let mut s = session();
    let mut order = Vec::new();
    let mut t = Duration::ZERO;
    for _ in 0..4 {
        let frames = sent(&s.poll(t));
        let acked: Vec<&Frame> = frames
            .iter()
            .filter(|f| f.buffer_id == buffer::C2D_ACK)
            .collect();
        assert_eq!(acked.len(), 1, "stop-and-wait: one frame in flight");
        order.push((acked[0].seq, Command::decode(&acked[0].payload).unwrap()));
        s.on_datagram(t + MS, &ack(buffer::C2D_ACK, acked[0].seq));
        t += 2 * MS;
    }
    assert_eq!(
        order,
        vec![
            (
                1,
                Command::CurrentDate {
                    date: "2026-12-13".into()
                }
            ),
            (
                2,
                Command::CurrentTime {
                    time: "T200000+0000".into()
                }
            ),
            (3, Command::AllSettings),
            (4, Command::AllStates),
        ]
    );
    assert_eq!(s.stats().acks_matched, 4);
    assert_eq!(s.pending_commands(), 0);
    assert!(!s.startup_complete());
    s.on_datagram(t, &event(&Event::AllSettingsChanged, 1));
    s.on_datagram(t, &event(&Event::AllStatesChanged, 2));
    assert!(s.startup_complete());
}

/// Polls for 200 ms (the link stays `Connected`), acking every command
/// frame; the commands sent.
fn run_acking(s: &mut Session, from: Duration) -> Vec<Command> {
    let mut sent_commands = Vec::new();
    let mut t = from;
    while t < from + 200 * MS {
        for frame in sent(&s.poll(t)) {
            if frame.buffer_id == buffer::C2D_ACK && frame.frame_type == FrameType::DataWithAck {
                sent_commands.push(Command::decode(&frame.payload).unwrap());
                s.on_datagram(t + MS, &ack(buffer::C2D_ACK, frame.seq));
            }
        }
        t += 5 * MS;
    }
    sent_commands
}

#[test]
fn all_states_is_asked_again_when_its_answer_lacked_the_battery() {
    let all_states = |commands: &[Command]| {
        commands
            .iter()
            .filter(|c| **c == Command::AllStates)
            .count()
    };
    // The battery and the flying state came: AllStates once (start-up).
    let mut s = session();
    let before = run_acking(&mut s, Duration::ZERO);
    s.on_datagram(
        1000 * MS,
        &event(&Event::BatteryStateChanged { percent: 90 }, 1),
    );
    let landed = Event::FlyingStateChanged {
        state: FlyingState::Landed,
    };
    s.on_datagram(200 * MS, &event(&landed, 2));
    s.on_datagram(200 * MS, &event(&Event::AllStatesChanged, 3));
    let after = run_acking(&mut s, 201 * MS);
    assert_eq!((all_states(&before), all_states(&after)), (1, 0));
    // The drone gave the battery up: AllStates again, at most 5 times.
    let mut s = session();
    let mut asked = all_states(&run_acking(&mut s, Duration::ZERO));
    s.on_datagram(200 * MS, &event(&landed, 1));
    for k in 0..8u8 {
        let t = (200 + 200 * u32::from(k)) * MS;
        s.on_datagram(t, &event(&Event::AllStatesChanged, 2 + k));
        asked += all_states(&run_acking(&mut s, t + MS));
    }
    assert_eq!(asked, 1 + 5);
}

#[test]
fn pcmd_goes_out_at_forty_hertz_on_deadlines() {
    let mut s = session();
    let mut all = Vec::new();
    let mut t = Duration::ZERO;
    while t < 1000 * MS {
        if t.as_millis().is_multiple_of(100) {
            keepalive(&mut s, t, (t.as_millis() / 100) as u8 + 1);
        }
        all.extend(sent(&s.poll(t)));
        t = s.next_deadline().max(t + MS / 2).min(t + 5 * MS);
    }
    let count = all
        .iter()
        .filter(|f| f.buffer_id == buffer::C2D_NON_ACK)
        .count();
    assert_eq!(count, 40, "one PCMD per 25 ms over one second");
    let seqs: Vec<u8> = all
        .iter()
        .filter(|f| f.buffer_id == buffer::C2D_NON_ACK)
        .map(|f| f.seq)
        .collect();
    assert_eq!(seqs, (1..=40).collect::<Vec<u8>>());
}

#[test]
fn a_pilot_command_older_than_200_ms_becomes_hover() {
    let mut s = session();
    let pilot = PilotCommand {
        roll_pct: 10,
        pitch_pct: 20,
        yaw_pct: -30,
        gaz_pct: 40,
        flag: 1,
    };
    s.set_pilot(Duration::ZERO, pilot);
    let mut seen = Vec::new();
    for step in 0..=12u32 {
        let t = step * 25 * MS;
        keepalive(&mut s, t, step as u8 + 1);
        for p in pcmds(&sent(&s.poll(t))) {
            seen.push((t, p));
        }
    }
    for (t, p) in seen {
        if t <= 200 * MS {
            assert_eq!(p.pitch_pct, 20, "fresh at {t:?}");
            assert!(p.use_roll_pitch);
        } else {
            assert_eq!(
                Pcmd {
                    timestamp_and_seq: 0,
                    ..p
                },
                Pcmd::default(),
                "stale at {t:?}"
            );
        }
    }
}

#[test]
fn watchdog_degrades_then_loses_the_link_and_hovers_until_resumed() {
    let config = SessionConfig::default();
    let mut s = session();
    let pilot = PilotCommand {
        pitch_pct: 50,
        flag: 1,
        ..PilotCommand::HOVER
    };
    keepalive(&mut s, 1000 * MS, 1);
    s.poll(1000 * MS);
    s.take_link_changes();
    let degraded_at = 1000 * MS + ms(config.link_degraded_ms);
    let lost_at = 1000 * MS + ms(config.link_lost_ms);
    s.set_pilot(degraded_at - MS, pilot);
    s.poll(degraded_at - MS);
    assert_eq!(s.link_state(), LinkState::Connected);
    assert!(
        s.next_deadline() <= degraded_at,
        "the watchdog is a deadline"
    );
    s.poll(degraded_at);
    assert_eq!(s.link_state(), LinkState::Degraded);
    let next = degraded_at + 25 * MS;
    s.set_pilot(next, pilot);
    let during = pcmds(&sent(&s.poll(next)));
    assert!(!during.is_empty());
    assert!(during.iter().all(|p| !p.use_roll_pitch && p.pitch_pct == 0));
    s.poll(lost_at - MS);
    assert_eq!(s.link_state(), LinkState::Degraded);
    s.poll(lost_at);
    assert_eq!(s.link_state(), LinkState::Lost);
    assert_eq!(
        s.take_link_changes(),
        vec![
            (degraded_at, LinkState::Degraded),
            (lost_at, LinkState::Lost)
        ]
    );
    // The drone is back: hover for resume_after_ms, then the pilot passes.
    let back = 3000 * MS;
    let queued = s.pending_commands();
    keepalive(&mut s, back, 2);
    assert_eq!(s.link_state(), LinkState::Connected);
    assert_eq!(s.pending_commands(), queued + 1, "AllStates asked again");
    let resume = back + ms(config.resume_after_ms);
    let mut t = back;
    let mut seq = 3u8;
    while t <= resume + 50 * MS {
        s.set_pilot(t, pilot);
        if t.as_millis().is_multiple_of(100) {
            keepalive(&mut s, t, seq);
            seq = seq.wrapping_add(1);
        }
        for p in pcmds(&sent(&s.poll(t))) {
            assert_eq!(p.use_roll_pitch, t >= resume, "at {t:?}");
        }
        t += 25 * MS;
    }
}

#[test]
fn drone_events_are_acked_duplicates_too_and_delivered_once() {
    let mut s = session();
    let hovering = [
        0x04, 0x7e, 0x2a, 0x0f, 0, 0, 0, 0x01, 0x04, 0x01, 0x00, 0x02, 0, 0, 0,
    ];
    s.on_datagram(MS, &hovering);
    s.on_datagram(2 * MS, &hovering);
    let out = s.poll(3 * MS);
    let acks: Vec<&Vec<u8>> = out.iter().filter(|d| d[0] == 1).collect();
    // Doc §2.10: `01 fe 01 08 00 00 00 2a`, then the ack buffer's seq 2.
    assert_eq!(acks[0], &vec![0x01, 0xfe, 0x01, 0x08, 0, 0, 0, 0x2a]);
    assert_eq!(acks[1], &vec![0x01, 0xfe, 0x02, 0x08, 0, 0, 0, 0x2a]);
    let events = s.take_events();
    assert_eq!(events.len(), 1);
    assert_eq!(
        events[0].1,
        Event::FlyingStateChanged {
            state: FlyingState::Hovering
        }
    );
    assert_eq!(s.stats().duplicates, 1);
    assert_eq!(s.flying_state(), Some(FlyingState::Hovering));
}

#[test]
fn pings_are_ponged_and_our_pongs_give_the_round_trip() {
    let mut s = session();
    let drone_ping = [
        0x02, 0x00, 0x07, 0x0f, 0, 0, 0, 0x0c, 0, 0, 0, 0x4e, 0x46, 0x05, 0x00,
    ];
    s.on_datagram(MS, &drone_ping);
    let out = s.poll(MS);
    assert!(out.contains(&vec![
        0x02, 0x01, 0x01, 0x0f, 0, 0, 0, 0x0c, 0, 0, 0, 0x4e, 0x46, 0x05, 0x00
    ]));
    let ping = sent(&out)
        .into_iter()
        .find(|f| f.buffer_id == buffer::PING)
        .expect("a ping at start");
    let pong = Frame {
        buffer_id: buffer::PONG,
        ..ping
    };
    s.on_datagram(38 * MS, &pong.encode().unwrap());
    assert_eq!(s.rtt(), Some(37 * MS));
}

#[test]
fn ordinary_commands_are_given_up_emergency_is_resent_until_acked() {
    let mut s = session();
    s.send(Duration::ZERO, Command::Emergency).unwrap();
    let mut emergencies = 0;
    let mut t = Duration::ZERO;
    while t < 3000 * MS {
        keepalive(&mut s, t, (t.as_millis() / 5) as u8);
        emergencies += sent(&s.poll(t))
            .iter()
            .filter(|f| f.buffer_id == buffer::C2D_EMERGENCY)
            .count();
        t += 5 * MS;
    }
    assert_eq!(emergencies, 20, "every 150 ms for 3 s, never given up");
    // CurrentDate and CurrentTime are POP commands: 6 sends each, then
    // dropped; AllSettings (RETRY) is still being resent.
    assert_eq!(s.stats().commands_given_up, 2);
    assert_eq!(
        s.pending_commands(),
        3,
        "Emergency and AllSettings in flight, AllStates queued"
    );
}

#[test]
fn critical_battery_in_the_air_lands_once_and_refuses_take_off() {
    let mut s = session();
    s.on_datagram(
        MS,
        &event(
            &Event::FlyingStateChanged {
                state: FlyingState::Flying,
            },
            1,
        ),
    );
    s.set_pilot(
        MS,
        PilotCommand {
            gaz_pct: 50,
            ..PilotCommand::HOVER
        },
    );
    s.on_datagram(
        2 * MS,
        &event(&Event::BatteryStateChanged { percent: 9 }, 1),
    );
    s.on_datagram(
        3 * MS,
        &event(&Event::BatteryStateChanged { percent: 8 }, 2),
    );
    assert_eq!(s.stats().failsafe_landings, 1);
    assert!(s.battery_critical());
    assert_eq!(
        s.send(4 * MS, Command::TakeOff),
        Err(SessionError::TakeOffRefused)
    );
    // Drain the start-up commands; Landing is queued behind them.
    let mut landing = false;
    let mut t = 5 * MS;
    let mut seq = 3;
    while t < 2000 * MS && !landing {
        keepalive(&mut s, t, seq);
        seq = seq.wrapping_add(1);
        for frame in sent(&s.poll(t)) {
            if frame.buffer_id == buffer::C2D_ACK {
                landing |= Command::decode(&frame.payload) == Ok(Command::Landing);
                s.on_datagram(t, &ack(buffer::C2D_ACK, frame.seq));
            }
            if frame.buffer_id == buffer::C2D_NON_ACK {
                let pcmd = pcmds(std::slice::from_ref(&frame))[0];
                assert_eq!(pcmd.gaz_pct, 0, "no gaz while landing on battery");
            }
        }
        t += 25 * MS;
    }
    assert!(landing, "the session sent Landing by itself");
}

#[test]
fn config_errors_name_the_field() {
    let bad = SessionConfig {
        link_degraded_ms: 600,
        ..SessionConfig::default()
    };
    assert_eq!(
        bad.validate(),
        Err(SessionConfigError::DegradedNotBeforeLost {
            degraded_ms: 600,
            lost_ms: 500
        })
    );
    let zero = SessionConfig {
        pcmd_period_ms: 0,
        ..SessionConfig::default()
    };
    assert_eq!(
        zero.validate(),
        Err(SessionConfigError::Zero {
            field: "pcmd_period_ms"
        })
    );
    assert_eq!(SessionConfig::default().validate(), Ok(()));
}

fn arb_event() -> impl Strategy<Value = Event> {
    prop_oneof![
        (0u8..=100).prop_map(|percent| Event::BatteryStateChanged { percent }),
        (0i32..9).prop_map(|v| Event::FlyingStateChanged {
            state: crate::event::flying_state_from_wire(v).unwrap()
        }),
        (0i32..6).prop_map(|v| Event::AlertStateChanged {
            state: AlertState::from_wire(v).unwrap()
        }),
        Just(Event::AllStatesChanged),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// No failsafe path emits Emergency: only an explicit request does.
    #[test]
    fn emergency_is_never_sent_unasked(
        steps in proptest::collection::vec((arb_event(), 0u64..700, any::<bool>(), any::<u8>()), 1..60),
    ) {
        let mut s = session();
        let mut t = Duration::ZERO;
        for (ev, gap_ms, pilot, seq) in steps {
            t += ms(gap_ms);
            s.on_datagram(t, &event(&ev, seq));
            if pilot {
                s.set_pilot(t, PilotCommand { roll_pct: 30, flag: 1, ..PilotCommand::HOVER });
                let _ = s.send(t, Command::TakeOff);
            }
            for frame in sent(&s.poll(t)) {
                prop_assert!(frame.buffer_id != buffer::C2D_EMERGENCY);
                if frame.buffer_id >= 10 && frame.frame_type != FrameType::Ack {
                    prop_assert!(Command::decode(&frame.payload) != Ok(Command::Emergency));
                }
            }
        }
    }

    #[test]
    fn arbitrary_datagrams_never_panic(
        datagrams in proptest::collection::vec(proptest::collection::vec(any::<u8>(), 0..64), 1..20),
    ) {
        let mut s = session();
        for (i, d) in datagrams.iter().enumerate() {
            let t = ms(i as u64 * 10);
            s.on_datagram(t, d);
            let _ = s.poll(t);
        }
    }
}

/// A Bebop gives a state event up after five resends, so under loss a
/// landing's `Landed` can be lost for good and the session would believe
/// the drone still lands (seen once in CI as a controller that believed a
/// landed drone hovered). When a take-off's or landing's end state has not
/// come 3 s after the command, AllStates is asked again, every 3 s, at
/// most 5 times; the end state coming stops it.
#[test]
fn an_end_state_given_up_by_the_drone_is_asked_for_again() {
    let mut s = session();
    let mut seq = 0u8;
    let mut next_seq = || {
        seq = seq.wrapping_add(1);
        seq
    };
    run_acking(&mut s, Duration::ZERO);
    let state = |state| Event::FlyingStateChanged { state };
    s.on_datagram(200 * MS, &event(&state(FlyingState::Landed), next_seq()));
    s.on_datagram(200 * MS, &event(&Event::AllStatesChanged, next_seq()));
    let mut asked_at = Vec::new();
    let mut t = 205 * MS;
    while t < 30_000 * MS {
        let at_ms = t.as_millis();
        if at_ms == 1_000 {
            s.send(t, Command::TakeOff).unwrap();
        }
        if at_ms == 1_500 {
            s.on_datagram(t, &event(&state(FlyingState::Hovering), next_seq()));
        }
        if at_ms == 5_000 {
            s.send(t, Command::Landing).unwrap();
        }
        if at_ms == 5_200 {
            // Landing comes; Landed never does, until the drone is asked.
            s.on_datagram(t, &event(&state(FlyingState::Landing), next_seq()));
        }
        if at_ms.is_multiple_of(100) {
            s.on_datagram(
                t,
                &event(&Event::BatteryStateChanged { percent: 80 }, next_seq()),
            );
        }
        for frame in sent(&s.poll(t)) {
            if frame.buffer_id == buffer::C2D_ACK && frame.frame_type == FrameType::DataWithAck {
                if Command::decode(&frame.payload).unwrap() == Command::AllStates && at_ms > 1_000 {
                    asked_at.push(at_ms);
                    // The answer: the drone is down (asked the second time).
                    if asked_at.len() == 2 {
                        s.on_datagram(t + MS, &event(&state(FlyingState::Landed), next_seq()));
                    }
                }
                s.on_datagram(t + MS, &ack(buffer::C2D_ACK, frame.seq));
            }
        }
        t += 5 * MS;
    }
    // The take-off's Hovering came in time: no ask for it. The landing's
    // Landed did not: asked 3 s after it, again 3 s later, then it came.
    assert_eq!(asked_at.len(), 2, "{asked_at:?}");
    assert!((8_000..8_050).contains(&asked_at[0]), "{asked_at:?}");
    assert!((11_000..11_050).contains(&asked_at[1]), "{asked_at:?}");
    assert_eq!(s.flying_state(), Some(FlyingState::Landed));
    assert_eq!(s.stats().state_checks, 2);
}
