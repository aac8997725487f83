//! The hip motor drive's messages (ICD section 6), shared by the CAN and UART
//! codecs.

use serde::{Deserialize, Serialize};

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
