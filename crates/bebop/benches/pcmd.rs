//! PCMD encode + decode cost (issue 5 target: ≤ 1 µs for the pair).
//!
//! Measures the controller's per-tick work: build the PCMD frame datagram from
//! a loop command, then split a datagram and decode the command back, as the
//! emulator would. `session_pcmd_tick` times one 25 ms tick of the whole
//! controller session (a datagram in, the due frames out).

#![allow(clippy::disallowed_methods, clippy::unwrap_used, clippy::expect_used)] // tests, benches and examples own their files, sockets and clocks, and fail loudly

use criterion::{Criterion, criterion_group, criterion_main};
use skyframe_bebop::Message;
use skyframe_bebop::session::{Session, SessionConfig, Startup};
use skyframe_bebop::{Command, Event, frames};
use skyframe_msgs::link::PilotCommand;
use std::hint::black_box;
use std::time::Duration;

fn pcmd(c: &mut Criterion) {
    let pilot = PilotCommand {
        roll_pct: 10,
        pitch_pct: -20,
        yaw_pct: 30,
        gaz_pct: -40,
        flag: 1,
    };
    c.bench_function("pcmd_encode_decode", |b| {
        b.iter(|| {
            let frame = Command::from(black_box(pilot))
                .to_frame(black_box(1))
                .expect("finite PCMD encodes");
            let datagram = frame.encode().expect("20-byte frame fits");
            let mut decoded = None;
            for frame in frames(black_box(&datagram)).flatten() {
                decoded = Command::decode(&frame.payload).ok();
            }
            black_box(decoded)
        })
    });
}

/// One 25 ms tick of the controller session: a navdata datagram in, then
/// everything due out (PCMD, and a ping every fourth tick).
fn session_tick(c: &mut Criterion) {
    let startup = Startup {
        date: "2026-12-13".into(),
        time: "T200000+0000".into(),
    };
    let mut session =
        Session::new(&SessionConfig::default(), &startup, Duration::ZERO).expect("valid config");
    let pilot = PilotCommand {
        pitch_pct: 30,
        flag: 1,
        ..PilotCommand::HOVER
    };
    let mut now = Duration::ZERO;
    let mut seq = 0u8;
    c.bench_function("session_pcmd_tick", |b| {
        b.iter(|| {
            now += Duration::from_millis(25);
            seq = seq.wrapping_add(1);
            let navdata = Event::BatteryStateChanged { percent: 80 }
                .to_frame(seq)
                .expect("a battery event encodes")
                .encode()
                .expect("a 12-byte frame fits");
            session.on_datagram(now, black_box(&navdata));
            session.set_pilot(now, pilot);
            black_box(session.poll(now))
        })
    });
}

criterion_group!(benches, pcmd, session_tick);
criterion_main!(benches);
