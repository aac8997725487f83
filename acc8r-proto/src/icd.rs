//! The ICD vocabulary in one place: the raw sample and its flags, the board's
//! STATUS, host → board commands, the hip drive's messages (ICD section 6), the
//! sample-rate range and the STATUS plausibility check. Every codec and every
//! other crate takes these from here.

use estimator::{AccelSample, G_MPS2, N_CHANNELS};
use serde::{Deserialize, Serialize};

use crate::stats::{DecodeStats, Detail, Problem, ProblemKind};

/// Nominal accelerometer scale, LSB per g (ICD section 3).
pub const NOMINAL_LSB_PER_G: f64 = 4096.0;
/// Resolver counts per revolution (ICD section 3).
pub const RESOLVER_COUNTS_PER_REV: f64 = 65536.0;

/// UART flag bits (ICD section 5), also used for samples assembled from CAN.
pub mod flags {
    /// Bit `n` (0..8) set: channel `n + 1` is overrange.
    pub const OVERRANGE_MASK: u16 = 0x00FF;
    /// Resolver loss of signal.
    pub const LOS: u16 = 1 << 8;
    /// Resolver degradation of signal.
    pub const DOS: u16 = 1 << 9;
    /// Resolver loss of tracking.
    pub const LOT: u16 = 1 << 10;
    /// Any resolver fault.
    pub const RESOLVER_FAULT_MASK: u16 = LOS | DOS | LOT;
}

/// Lowest sample rate the board takes, Hz (ICD section 1).
pub const MIN_RATE_HZ: u16 = 100;
/// Highest sample rate the board takes, Hz (ICD section 1).
pub const MAX_RATE_HZ: u16 = 2000;
/// The ICD's sample-rate range, Hz.
pub const RATE_RANGE_HZ: std::ops::RangeInclusive<u16> = MIN_RATE_HZ..=MAX_RATE_HZ;

/// True when `fs_hz` is a rate the board takes.
pub fn rate_allowed(fs_hz: u16) -> bool {
    RATE_RANGE_HZ.contains(&fs_hz)
}

/// A sample as the board sent it (after transport decoding and unwrapping).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct RawSample {
    /// Sequence number, unwrapped to 64 bits.
    pub seq: u64,
    /// Board time of the sample, µs, unwrapped to 64 bits.
    pub board_time_us: u64,
    /// The eight accelerometer channels, ADC counts (ch1 first).
    pub counts: [i16; N_CHANNELS],
    /// Resolver counts, 65536 per revolution, increasing with ψ.
    pub resolver: u16,
    /// The ICD's UART flag bits (see [`flags`]).
    pub flags: u16,
}

impl RawSample {
    /// True when channel `index` (0-based) has its overrange flag set or sits at a rail.
    pub fn overrange(&self, index: usize) -> bool {
        let c = self.counts[index];
        (self.flags >> index) & 1 == 1 || c == i16::MIN || c == i16::MAX
    }

    /// True when the resolver reported any fault (LOS, DOS or LOT).
    pub fn resolver_fault(&self) -> bool {
        self.flags & flags::RESOLVER_FAULT_MASK != 0
    }

    /// Resolver angle without the zero offset, rad in [0, 2π).
    pub fn resolver_raw_rad(&self) -> f64 {
        f64::from(self.resolver) * std::f64::consts::TAU / RESOLVER_COUNTS_PER_REV
    }
}

/// Nominal conversion from counts to m/s² (ICD section 3): `counts / 4096 · g`.
pub fn nominal_counts_to_mps2(counts: i16) -> f64 {
    f64::from(counts) / NOMINAL_LSB_PER_G * G_MPS2
}

impl RawSample {
    /// Nominal conversion (no calibration) to specific force, carrying the
    /// overrange flags.
    pub fn to_accel_nominal(&self) -> AccelSample {
        let mut accel_mps2 = [0.0; N_CHANNELS];
        let mut overrange = 0u8;
        for (i, a) in accel_mps2.iter_mut().enumerate() {
            *a = nominal_counts_to_mps2(self.counts[i]);
            if self.overrange(i) {
                overrange |= 1 << i;
            }
        }
        AccelSample {
            accel_mps2,
            overrange,
            missing: 0,
        }
    }
}

/// Board heartbeat (ICD STATUS).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct BoardStatus {
    /// Firmware major version.
    pub fw_major: u8,
    /// Firmware minor version.
    pub fw_minor: u8,
    /// Sample rate, Hz.
    pub fs_hz: u16,
    /// 0 init, 1 running, 2 fault.
    pub state: u8,
    /// Board's error counter.
    pub error_count: u8,
}

/// Counts `bad_value` for a STATUS whose sample rate is outside 100–2000 Hz or
/// whose state is not 0, 1 or 2 (the ICD defines no others), handing each
/// problem to `out` (as a [`Problem`], or as a decoder's event).
pub fn check_status<E: From<Problem>>(
    status: &BoardStatus,
    stats: &mut DecodeStats,
    at: u64,
    out: &mut impl FnMut(E),
) {
    if !rate_allowed(status.fs_hz) {
        let value = Detail::Value(i64::from(status.fs_hz));
        stats.report(ProblemKind::BadValue, 1, at, value, out);
    }
    if status.state > 2 {
        let value = Detail::Value(i64::from(status.state));
        stats.report(ProblemKind::BadValue, 1, at, value, out);
    }
}

/// Host → board commands.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Command {
    /// Resume streaming (UART).
    Start,
    /// Halt streaming (UART).
    Stop,
    /// Change the sample rate, Hz.
    SetRate {
        /// New rate, Hz (100..=2000).
        fs_hz: u16,
    },
}

/// Bits of [`MotorFeedback::state`].
pub mod state_bits {
    /// The drive is enabled.
    pub const ENABLED: u8 = 1 << 0;
    /// The drive reports a fault.
    pub const FAULT: u8 = 1 << 1;
    /// The drive's 50 ms command watchdog tripped.
    pub const WATCHDOG_TRIPPED: u8 = 1 << 2;
}

/// MOTOR_CMD mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MotorMode {
    /// 0: drive disabled.
    Disabled = 0,
    /// 1: torque mode, setpoint in mN·m.
    Torque = 1,
    /// 2: position mode, setpoint is the hip angle θ1 in µrad.
    Position = 2,
}

impl MotorMode {
    /// The mode for a wire value, `None` for values the ICD does not define.
    pub fn from_u8(value: u8) -> Option<Self> {
        match value {
            0 => Some(MotorMode::Disabled),
            1 => Some(MotorMode::Torque),
            2 => Some(MotorMode::Position),
            _ => None,
        }
    }
}

/// Host → drive command (CAN 0x140, UART type 0x20).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct MotorCommand {
    /// Mode.
    pub mode: MotorMode,
    /// Watchdog counter; the host increments it with every command (wrapping).
    pub counter: u8,
    /// mN·m in torque mode, µrad of θ1 in position mode.
    pub setpoint: i32,
}

/// Drive → host feedback (CAN 0x141, UART type 0x21).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct MotorFeedback {
    /// Hip angle θ1, µrad.
    pub hip_angle_urad: i32,
    /// Hip angular velocity, mrad/s.
    pub hip_velocity_mradps: i16,
    /// State bits (see [`state_bits`]).
    pub state: u8,
    /// The drive's counter: CAN only, the UART packet has none (`None` there).
    pub counter: Option<u8>,
}

impl MotorFeedback {
    /// Hip angle θ1, rad.
    pub fn hip_angle_rad(&self) -> f64 {
        f64::from(self.hip_angle_urad) * 1e-6
    }

    /// Hip angular velocity, rad/s.
    pub fn hip_velocity_radps(&self) -> f64 {
        f64::from(self.hip_velocity_mradps) * 1e-3
    }

    /// Bit 0: the drive is enabled.
    pub fn enabled(&self) -> bool {
        self.state & state_bits::ENABLED != 0
    }

    /// Bit 1: the drive reports a fault.
    pub fn fault(&self) -> bool {
        self.state & state_bits::FAULT != 0
    }

    /// Bit 2: the command watchdog tripped.
    pub fn watchdog_tripped(&self) -> bool {
        self.state & state_bits::WATCHDOG_TRIPPED != 0
    }
}
