//! The hip drive end to end on the simulated rig (`mock:driven`), on every
//! link (`uart`, `slcan`, `can` through the real transports and decoders,
//! `none` directly): MOTOR_CMD from [`DriveGuard`] through
//! `Source::control().send_motor`, the simulated drive's MOTOR_FB back as
//! `SourceEvent::MotorFeedback`. Fault injection — samples stop, a drive
//! fault, a limit exceeded, an interrupt, the host gone — each time the
//! drive is disabled within 50 ms of board time, as its own feedback shows.
#![allow(clippy::unwrap_used)]

use std::f64::consts::TAU;
use std::time::Duration;

use acc8r_proto::{MotorCommand, MotorFeedback, MotorMode};
use drivers::SourceEvent;
use rig::drive::{DriveGuard, SafetyLimits, Setpoint, Stop, StopReason};
use rig::sim_source::{self, MockLink};
use sim::wire::Faults;
use sim::{DriveModel, MockConfig, Scenario};

const LINKS: [MockLink; 4] = [
    MockLink::Uart,
    MockLink::Slcan,
    MockLink::Can,
    MockLink::None,
];
/// The ICD's drive watchdog, and what every stop must beat, µs of board time.
const WATCHDOG_US: u64 = 50_000;
/// The drive stays disabled until then, µs: on SLCAN the host joins after
/// the board's first TIME frame, so its first second of samples arrives in a
/// burst with the next TIME frame (ICD-NOTES 14); motion starts once the
/// samples are live.
const T0_US: u64 = 1_200_000;
const T0_S: f64 = 1.2;

/// What the test does to the run.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Inject {
    Nothing,
    /// The source's samples are swallowed from this board time on (the
    /// drive's feedback still arrives).
    SamplesStop(u64),
    /// Ctrl-C at this board time (`guard.stop(Interrupted)`).
    Interrupt(u64),
    /// The host stops sending anything at this board time (killed).
    HostGone(u64),
}

#[derive(Debug, Default)]
struct Run {
    /// (board time of the sample it came with, feedback).
    feedback: Vec<(u64, MotorFeedback)>,
    /// (board time of the sample it answered, feedback messages seen before
    /// it was sent, command).
    commands: Vec<(u64, usize, MotorCommand)>,
    stop: Option<Stop>,
}

impl Run {
    /// Board time of the first feedback at or after `from_us` showing the
    /// drive disabled.
    fn disabled_at(&self, from_us: u64) -> Option<(u64, MotorFeedback)> {
        self.feedback
            .iter()
            .find(|(t, f)| *t >= from_us && !f.enabled())
            .copied()
    }

    /// Board time of the first feedback showing the drive enabled.
    fn first_enabled(&self) -> Option<u64> {
        self.feedback.iter().find(|(_, f)| f.enabled()).map(|f| f.0)
    }

    /// True when every command sent after feedback message `index` had been
    /// received is a disable command.
    fn only_disables_after_feedback(&self, index: usize) -> bool {
        self.commands
            .iter()
            .filter(|(_, seen, _)| *seen > index)
            .all(|(_, _, c)| c.mode == MotorMode::Disabled)
    }
}

fn config(board_drive: DriveModel, seconds: f64) -> MockConfig {
    let mut c = MockConfig::new(Scenario::Driven);
    c.board.drive = board_drive;
    c.duration_s = Some(seconds);
    c
}

/// Runs `setpoint(t_s)` for `seconds` of board time on `link`.
fn run(
    link: MockLink,
    limits: SafetyLimits,
    drive: DriveModel,
    seconds: f64,
    inject: Inject,
    setpoint: impl Fn(f64) -> Setpoint,
) -> Run {
    let config = config(drive, T0_S + seconds);
    let mut src = sim_source::open(&config, link, Faults::none()).unwrap();
    src.start().unwrap();
    let mut guard = DriveGuard::new(&limits, config.fs_hz).unwrap();
    let mut out = Run::default();
    let mut board_us = 0u64;
    for _ in 0..200_000 {
        // In process the simulation never goes quiet: a wall-clock timeout
        // would only mean the machine is busy, so wait longer than on a real
        // link (the simulated links end their stream with one timeout).
        let Some(ev) = src.next_event(Duration::from_millis(500)).unwrap() else {
            if !matches!(inject, Inject::HostGone(t) if board_us >= t) {
                let stop = guard.on_no_sample();
                let cmd = guard.disable_command();
                src.control().unwrap().send_motor(&cmd).unwrap();
                out.commands.push((board_us, out.feedback.len(), cmd));
                out.stop.get_or_insert(stop);
            }
            continue;
        };
        match ev {
            SourceEvent::Sample(s) => {
                board_us = s.raw.board_time_us;
                let gone = matches!(inject, Inject::HostGone(t) if board_us >= t);
                if matches!(inject, Inject::SamplesStop(t) if board_us >= t) || gone {
                    continue;
                }
                if matches!(inject, Inject::Interrupt(t) if board_us >= t) {
                    guard.stop(StopReason::Interrupted);
                }
                let cmd = match guard.on_sample(board_us).and_then(|()| {
                    guard.command(match board_us.checked_sub(T0_US) {
                        Some(t) => setpoint(t as f64 * 1e-6),
                        None => Setpoint::Disabled,
                    })
                }) {
                    Ok(c) => c,
                    Err(stop) => {
                        out.stop.get_or_insert(stop);
                        guard.disable_command()
                    }
                };
                src.control().unwrap().send_motor(&cmd).unwrap();
                out.commands.push((board_us, out.feedback.len(), cmd));
            }
            SourceEvent::MotorFeedback { feedback, .. } => {
                out.feedback.push((board_us, feedback));
                if let Err(stop) = guard.on_feedback(&feedback) {
                    out.stop.get_or_insert(stop);
                }
            }
            SourceEvent::EndOfStream => break,
            _ => {}
        }
    }
    src.stop().unwrap();
    out
}

fn sine(amplitude_rad: f64, f_hz: f64) -> impl Fn(f64) -> Setpoint {
    move |t| Setpoint::Position {
        theta1_rad: amplitude_rad * (TAU * f_hz * t).sin(),
    }
}

#[test]
fn position_mode_follows_a_commanded_sine_on_every_link() {
    // 15° at 1 Hz, the lower bar swinging freely (near its resonance).
    // Stated tolerance: 10 mrad (0.57°) between θ1 in the feedback and the
    // commanded sine one sample period earlier (a setpoint sent with sample k
    // takes effect at sample k + 1). The error budget: the 20 Hz loop's
    // stiffness Kp = J(2π·20 Hz)² against the torque gravity, inertia and the
    // swinging lower bar need (a few N·m: a few mrad), plus the setpoint
    // extrapolation over one period (½·A·ω²·h² ≈ 0.02 mrad).
    let a = 15f64.to_radians();
    for link in LINKS {
        let r = run(
            link,
            SafetyLimits::default(),
            DriveModel::default(),
            3.0,
            Inject::Nothing,
            sine(a, 1.0),
        );
        assert!(r.stop.is_none(), "{link}: {:?}", r.stop);
        assert!(
            r.feedback.len() >= 1490,
            "{link}: {} feedback",
            r.feedback.len()
        );
        // Counters step by one on every command.
        for w in r.commands.windows(2) {
            assert_eq!(w[1].2.counter, w[0].2.counter.wrapping_add(1), "{link}");
        }
        let mut worst: f64 = 0.0;
        let mut peak: f64 = 0.0;
        for (t, f) in r.feedback.iter().filter(|(t, _)| *t >= T0_US + 500_000) {
            assert!(
                f.enabled() && !f.fault() && !f.watchdog_tripped(),
                "{link} at {t}"
            );
            let want = a * (TAU * ((*t - T0_US) as f64 * 1e-6 - 0.002)).sin();
            worst = worst.max((f.hip_angle_rad() - want).abs());
            peak = peak.max(f.hip_angle_rad().abs());
        }
        assert!(worst < 0.010, "{link}: worst tracking error {worst} rad");
        if std::env::var_os("SHOW_TRACKING").is_some() {
            panic!("{link}: worst {worst} rad, peak {peak} rad");
        }
        assert!((peak - a).abs() < 0.010, "{link}: peak {peak} rad of {a}");
        if link == MockLink::Can {
            // CAN feedback carries the drive's own counter, one per message.
            for w in r.feedback.windows(2) {
                let (a, b) = (w[0].1.counter.unwrap(), w[1].1.counter.unwrap());
                assert_eq!(b, a.wrapping_add(1));
            }
        }
    }
}

#[test]
fn torque_mode_applies_the_torque() {
    // 0.2 N·m for 20 ms from rest on the hanging rig: θ̈1 ≈ τ / J at first
    // (gravity's restoring torque is second order in θ over that time), so
    // θ̇1 ≈ τ t / J, with J = a − b²/d the hip's effective inertia with the
    // knee free and the bars in line (Lagrange: θ̈1 = τ·(M⁻¹)₁₁ = τ d / (ad − b²)).
    let config = config(DriveModel::default(), 1.0);
    let sim = sim::Simulation::new(&config).unwrap();
    let j = sim.dynamics().min_hip_inertia_kgm2();
    let r = run(
        MockLink::Uart,
        SafetyLimits::default(),
        DriveModel::default(),
        0.2,
        Inject::Nothing,
        |t| {
            if t < 0.020 {
                Setpoint::Torque { torque_nm: 0.2 }
            } else {
                Setpoint::Disabled
            }
        },
    );
    // The torque acts from the sample after the first command (t = 2 ms) to
    // the first after the last (22 ms): 20 ms.
    let (_, f) = r
        .feedback
        .iter()
        .find(|(t, _)| *t == T0_US + 22_000)
        .unwrap();
    let want = 0.2 * 0.020 / j;
    let got = f.hip_velocity_radps();
    assert!(
        (got - want).abs() < 0.05 * want + 0.002,
        "θ̇1 {got} rad/s, expected {want}"
    );
}

#[test]
fn samples_stopping_disables_the_drive_within_50_ms() {
    for link in LINKS {
        let t_stop = T0_US + 1_000_000;
        let r = run(
            link,
            SafetyLimits::default(),
            DriveModel::default(),
            1.5,
            Inject::SamplesStop(t_stop),
            sine(0.2, 1.0),
        );
        let (t, f) = r.disabled_at(t_stop).unwrap();
        assert!(
            t - t_stop <= WATCHDOG_US,
            "{link}: disabled {} µs after",
            t - t_stop
        );
        // The host sent nothing after the samples stopped, so the drive's
        // own watchdog disabled it.
        assert!(f.watchdog_tripped(), "{link}: {f:?}");
        assert!(r
            .commands
            .iter()
            .all(|(t, _, c)| *t < t_stop || c.mode == MotorMode::Disabled));
    }
}

#[test]
fn drive_fault_stops_the_run_and_the_drive() {
    for link in LINKS {
        let drive = DriveModel {
            fault_at_s: Some(T0_S + 0.8),
            ..DriveModel::default()
        };
        let r = run(
            link,
            SafetyLimits::default(),
            drive,
            1.2,
            Inject::Nothing,
            sine(0.2, 1.0),
        );
        let (t, f) = r.disabled_at(T0_US + 800_000).unwrap();
        assert!(
            t - (T0_US + 800_000) <= WATCHDOG_US && f.fault(),
            "{link}: {t} {f:?}"
        );
        let stop = r.stop.clone().unwrap();
        assert_eq!(stop.reason, StopReason::DriveFault, "{link}");
        // After the fault was seen, only disable commands went out.
        let seen = r.feedback.iter().position(|(_, f)| f.fault()).unwrap();
        assert!(r.only_disables_after_feedback(seen), "{link}");
    }
}

#[test]
fn limit_exceeded_disables_and_no_motion_command_follows() {
    // A torque that swings the hip up past θ1 = 0.3 rad (limit 0.3 rad).
    let limits = SafetyLimits {
        theta1_max_rad: 0.3,
        ..SafetyLimits::default()
    };
    for link in LINKS {
        let r = run(
            link,
            limits,
            DriveModel::default(),
            1.5,
            Inject::Nothing,
            |_| Setpoint::Torque { torque_nm: 4.0 },
        );
        let stop = r.stop.clone().unwrap();
        assert_eq!(stop.reason.kind(), "limit_exceeded", "{link}: {stop}");
        assert!(stop.to_string().contains("safety.theta1_max_rad"), "{stop}");
        let over = r
            .feedback
            .iter()
            .position(|(_, f)| f.hip_angle_rad() > 0.3)
            .unwrap();
        let first_over = r.feedback[over].0;
        let (t, _) = r.disabled_at(first_over).unwrap();
        assert!(
            t - first_over <= WATCHDOG_US,
            "{link}: {} µs",
            t - first_over
        );
        assert!(
            r.only_disables_after_feedback(over),
            "{link}: a motion command after the limit was exceeded"
        );
    }
}

#[test]
fn a_setpoint_beyond_the_limits_is_never_sent() {
    let limits = SafetyLimits {
        theta1_max_rad: 0.25,
        ..SafetyLimits::default()
    };
    // A sine of 0.3 rad: refused at the sample where it first passes 0.25.
    let r = run(
        MockLink::Uart,
        limits,
        DriveModel::default(),
        1.0,
        Inject::Nothing,
        sine(0.3, 1.0),
    );
    assert!(r
        .commands
        .iter()
        .all(|(_, _, c)| c.mode != MotorMode::Position || c.setpoint <= 250_000));
    let stop = r.stop.clone().unwrap();
    assert_eq!(stop.reason.kind(), "limit_exceeded");
    let (t, _) = r.disabled_at(stop.board_time_us.unwrap()).unwrap();
    assert!(t - stop.board_time_us.unwrap() <= WATCHDOG_US);
}

#[test]
fn interrupt_disables_within_one_sample() {
    for link in LINKS {
        let t_int = T0_US + 700_000;
        let r = run(
            link,
            SafetyLimits::default(),
            DriveModel::default(),
            1.0,
            Inject::Interrupt(t_int),
            sine(0.2, 1.0),
        );
        assert_eq!(r.stop.clone().unwrap().reason, StopReason::Interrupted);
        let (t, f) = r.disabled_at(t_int).unwrap();
        // A disable command, not the watchdog: within one sample period.
        assert!(
            t - t_int <= 4_000 && !f.watchdog_tripped(),
            "{link}: {t} {f:?}"
        );
    }
}

#[test]
fn host_gone_leaves_the_drive_watchdog_to_disable_it() {
    for link in LINKS {
        let t_gone = T0_US + 600_000;
        let r = run(
            link,
            SafetyLimits::default(),
            DriveModel::default(),
            1.0,
            Inject::HostGone(t_gone),
            sine(0.2, 1.0),
        );
        assert!(r.first_enabled().is_some_and(|t| t < t_gone), "{link}");
        let last = r.commands.last().unwrap().0;
        let (t, f) = r.disabled_at(last).unwrap();
        assert!(f.watchdog_tripped(), "{link}: {f:?}");
        // Exactly 50 ms after the last command took effect (the sample
        // after it was sent), not before.
        assert_eq!(t - (last + 2000), WATCHDOG_US, "{link}");
        assert!(r
            .feedback
            .iter()
            .any(|(t2, f)| *t2 < t && *t2 > last && f.enabled()));
    }
}

#[test]
fn same_commands_same_motion() {
    let a = run(
        MockLink::Can,
        SafetyLimits::default(),
        DriveModel::default(),
        1.0,
        Inject::Nothing,
        sine(0.3, 2.0),
    );
    let b = run(
        MockLink::Can,
        SafetyLimits::default(),
        DriveModel::default(),
        1.0,
        Inject::Nothing,
        sine(0.3, 2.0),
    );
    assert_eq!(a.feedback, b.feedback);
}
