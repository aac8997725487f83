//! Board scheduling: what the simulated board does at each sample tick,
//! whatever the link. It takes the sample (numbering it and giving it its
//! board time), says when a STATUS heartbeat (and with it, on CAN, a TIME
//! frame) is due, keeps the streaming state and the error counter, carries
//! out the host's START / STOP / SET_RATE and makes a rate change take effect
//! at the next sample. See [the board's clock](super#the-boards-clock) and
//! [ICD points this model decides](super#icd-points-this-model-decides).

use acc8r_proto::icd::{
    rate_allowed, BoardStatus, Command, MotorCommand, MotorFeedback, RawSample,
};
use acc8r_proto::stats::DecodeStats;
use acc8r_proto::uart::{UartDecoder, UartEvent};
use estimator::PendulumState;

use super::WireStats;
use crate::{MockConfig, MockError, Simulation, MOCK_FIRMWARE};

const US_PER_S: u64 = 1_000_000;

/// One sample tick: the sample and what is due with it.
#[derive(Debug, Clone, Copy)]
pub(super) struct SampleTick {
    /// The sample as the board numbered it (`seq` and board time unwrapped).
    pub sample: RawSample,
    /// The true pendulum state at the sample instant.
    pub truth: PendulumState,
    /// The simulation's time of the sample instant, s.
    pub true_time_s: f64,
    /// The STATUS to send before the sample, when a heartbeat is due (the
    /// first sample at or after each whole second of board time).
    pub status: Option<BoardStatus>,
    /// The hip drive's MOTOR_FB for this sample (`driven` only), sent after it.
    pub motor_feedback: Option<MotorFeedback>,
    /// The board's stream has stopped (`[drive] samples_stop_at_s`): only
    /// the drive's MOTOR_FB goes out.
    pub samples_stopped: bool,
}

/// A rate change waiting for the next sample: the new rate and its simulation.
#[derive(Debug, Clone)]
struct PendingRate {
    fs_hz: u16,
    sim: Simulation,
}

/// The board's sampling, clock, heartbeat and command state.
#[derive(Debug, Clone)]
pub(super) struct Schedule {
    config: MockConfig,
    sim: Simulation,
    fs_hz: u16,
    /// The current rate's first sample is numbered from this one…
    epoch_seq: u64,
    /// …whose board time this is.
    epoch_us: u64,
    next_seq: u64,
    last_time_us: u64,
    pending: Option<PendingRate>,
    next_heartbeat_us: u64,
    streaming: bool,
    commands: UartDecoder,
    error_count: u8,
}

impl Schedule {
    /// A board running `config` (validated as by [`Simulation::new`]),
    /// streaming from the start.
    pub(super) fn new(config: &MockConfig) -> Result<Self, MockError> {
        let sim = Simulation::new(config)?;
        Ok(Self {
            config: config.clone(),
            fs_hz: sim.fs_hz() as u16,
            sim,
            epoch_seq: 0,
            epoch_us: 0,
            next_seq: 0,
            last_time_us: 0,
            pending: None,
            next_heartbeat_us: 0,
            streaming: true,
            commands: UartDecoder::at_packet_boundary(),
            error_count: 0,
        })
    }

    pub(super) fn fs_hz(&self) -> u16 {
        self.fs_hz
    }

    pub(super) fn next_seq(&self) -> u64 {
        self.next_seq
    }

    pub(super) fn is_streaming(&self) -> bool {
        self.streaming
    }

    pub(super) fn simulation(&self) -> &Simulation {
        &self.sim
    }

    pub(super) fn command_stats(&self) -> &DecodeStats {
        self.commands.stats()
    }

    /// Board time of the next sample, µs.
    pub(super) fn next_board_time_us(&self) -> u64 {
        match &self.pending {
            Some(p) => self.next_board_time_us_at(p.fs_hz),
            None => self.epoch_us + offset_us(self.next_seq - self.epoch_seq, self.fs_hz),
        }
    }

    /// The board time of the next sample if it is the first at `fs_hz`.
    fn next_board_time_us_at(&self, fs_hz: u16) -> u64 {
        if self.next_seq == 0 {
            0
        } else {
            self.last_time_us + offset_us(1, fs_hz)
        }
    }

    /// The STATUS the board sends now.
    pub(super) fn status(&self) -> BoardStatus {
        BoardStatus {
            fw_major: MOCK_FIRMWARE.0,
            fw_minor: MOCK_FIRMWARE.1,
            fs_hz: self.fs_hz,
            state: 1,
            error_count: self.error_count,
        }
    }

    /// Takes the next sample, switching to a pending rate first.
    pub(super) fn take(&mut self, stats: &mut WireStats) -> SampleTick {
        let t_us = self.next_board_time_us();
        self.apply_pending_rate(stats);
        let true_time_s = self.sim.true_time_s();
        let (mut sample, truth) = self.sim.next_sample();
        sample.seq = self.next_seq;
        sample.board_time_us = t_us;
        self.next_seq += 1;
        self.last_time_us = t_us;
        stats.samples += 1;
        let heartbeat = t_us >= self.next_heartbeat_us;
        if heartbeat {
            self.next_heartbeat_us = (t_us / US_PER_S + 1) * US_PER_S;
        }
        SampleTick {
            sample,
            truth,
            true_time_s,
            status: heartbeat.then(|| self.status()),
            motor_feedback: self.sim.last_drive_feedback(),
            samples_stopped: self.sim.drive().is_some_and(|d| {
                d.model()
                    .samples_stop_at_s
                    .is_some_and(|s| t_us as f64 * 1e-6 >= s)
            }),
        }
    }

    /// Takes the host's UART bytes: START, STOP and SET_RATE are carried out,
    /// other valid packets counted and ignored, bad bytes counted by the
    /// command decoder.
    pub(super) fn receive_uart(&mut self, bytes: &[u8], stats: &mut WireStats) {
        let mut packets = Vec::new();
        self.commands.push_with(bytes, &mut |e| match e {
            UartEvent::Command(c) => packets.push(Host::Board(c)),
            UartEvent::MotorCommand(c) => packets.push(Host::Drive(c)),
            UartEvent::Problem(_) => {}
            _ => packets.push(Host::Other),
        });
        for p in packets {
            match p {
                Host::Board(c) => self.command(c, stats),
                Host::Drive(c) => self.motor_command(c, stats),
                Host::Other => stats.ignored_packets += 1,
            }
        }
    }

    /// A MOTOR_CMD from the host (any link): to the simulated drive, for
    /// the next sample; counted as ignored when the scenario has none.
    pub(super) fn motor_command(&mut self, command: MotorCommand, stats: &mut WireStats) {
        if self.sim.command_drive(command) {
            stats.motor_commands += 1;
        } else {
            stats.ignored_packets += 1;
        }
    }

    fn command(&mut self, command: Command, stats: &mut WireStats) {
        match command {
            Command::Start => self.streaming = true,
            Command::Stop => self.streaming = false,
            Command::SetRate { fs_hz } if fs_hz == self.fs_hz => self.pending = None,
            // The rebuilt simulation could not replay the drive's commands.
            Command::SetRate { .. } if self.sim.drive().is_some() => {
                stats.rejected_commands += 1;
                self.error_count = self.error_count.wrapping_add(1);
                return;
            }
            Command::SetRate { fs_hz } => {
                let mut config = self.config.clone();
                config.fs_hz = f64::from(fs_hz);
                // Outside the ICD's range, or a rate the board model cannot run.
                let sim = rate_allowed(fs_hz)
                    .then(|| Simulation::new(&config).ok())
                    .flatten();
                let Some(sim) = sim else {
                    stats.rejected_commands += 1;
                    self.error_count = self.error_count.wrapping_add(1);
                    return;
                };
                self.pending = Some(PendingRate { fs_hz, sim });
            }
        }
        stats.commands += 1;
    }

    /// Switches to a pending rate: the new simulation is run, unsent, up to
    /// the board time of the sample about to be taken.
    fn apply_pending_rate(&mut self, stats: &mut WireStats) {
        let Some(PendingRate { fs_hz, mut sim }) = self.pending.take() else {
            return;
        };
        let t_us = self.next_board_time_us_at(fs_hz);
        let skip = (t_us as f64 * 1e-6 * f64::from(fs_hz)).round() as u64;
        for _ in 0..skip {
            sim.next_sample();
        }
        if self.next_seq > 0 {
            self.epoch_seq = self.next_seq - 1;
            self.epoch_us = self.last_time_us;
        }
        self.sim = sim;
        self.fs_hz = fs_hz;
        self.config.fs_hz = f64::from(fs_hz);
        stats.rate_changes += 1;
    }
}

/// A valid packet from the host.
enum Host {
    Board(Command),
    Drive(MotorCommand),
    Other,
}

/// `round(n / fs · 10⁶)`, as the [`Simulation`] computes board time.
fn offset_us(n: u64, fs_hz: u16) -> u64 {
    ((n as f64 / f64::from(fs_hz)) * 1e6).round() as u64
}
