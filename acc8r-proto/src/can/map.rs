//! The frame map: names of the DBC messages and signals the decoder and
//! encoder use (the defaults are `acc8r.dbc`'s).

use estimator::N_CHANNELS;
use serde::{Deserialize, Serialize};

/// Names of the messages and signals the decoder uses. The defaults are those
/// of `acc8r.dbc`; a rig file can rename any of them.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default)]
pub struct CanMap {
    /// The three frames of a sample (ACC_A, ACC_B, ACC_C). Each must hold the
    /// `seq` signal; the channel, resolver and flag signals may sit in any of
    /// them, each in exactly one.
    pub acc_messages: [String; 3],
    /// The TIME message (holds `seq` and `board_time`).
    pub time_message: String,
    /// The STATUS message.
    pub status_message: String,
    /// The hip drive's command message, if any.
    pub motor_command_message: Option<String>,
    /// The hip drive's feedback message, if any.
    pub motor_feedback_message: Option<String>,
    /// Sequence number signal, in each ACC message and in TIME.
    pub seq: String,
    /// Accelerometer channels ch1..ch8.
    pub channels: [String; N_CHANNELS],
    /// Resolver counts.
    pub resolver: String,
    /// Overrange flags of ch1..ch8.
    pub overrange: [String; N_CHANNELS],
    /// Resolver loss of signal.
    pub los: String,
    /// Resolver degradation of signal.
    pub dos: String,
    /// Resolver loss of tracking.
    pub lot: String,
    /// Board time signal in TIME.
    pub board_time: String,
    /// STATUS: firmware major.
    pub fw_major: String,
    /// STATUS: firmware minor.
    pub fw_minor: String,
    /// STATUS: sample rate, Hz.
    pub sample_rate: String,
    /// STATUS: state.
    pub state: String,
    /// STATUS: error counter.
    pub error_count: String,
    /// MOTOR_CMD: mode.
    pub motor_mode: String,
    /// MOTOR_CMD: watchdog counter.
    pub motor_command_counter: String,
    /// MOTOR_CMD: setpoint.
    pub motor_setpoint: String,
    /// MOTOR_FB: hip angle (raw µrad).
    pub hip_angle: String,
    /// MOTOR_FB: hip velocity (raw mrad/s).
    pub hip_velocity: String,
    /// MOTOR_FB: enabled bit.
    pub motor_enabled: String,
    /// MOTOR_FB: fault bit.
    pub motor_fault: String,
    /// MOTOR_FB: watchdog-tripped bit.
    pub motor_watchdog_tripped: String,
    /// MOTOR_FB: counter.
    pub motor_feedback_counter: String,
}

impl Default for CanMap {
    fn default() -> Self {
        let s = |x: &str| x.to_string();
        Self {
            acc_messages: [s("ACC_A"), s("ACC_B"), s("ACC_C")],
            time_message: s("TIME"),
            status_message: s("STATUS"),
            motor_command_message: Some(s("MOTOR_CMD")),
            motor_feedback_message: Some(s("MOTOR_FB")),
            seq: s("seq"),
            channels: std::array::from_fn(|i| format!("ch{}", i + 1)),
            resolver: s("resolver"),
            overrange: std::array::from_fn(|i| format!("ovr_ch{}", i + 1)),
            los: s("los"),
            dos: s("dos"),
            lot: s("lot"),
            board_time: s("board_time"),
            fw_major: s("fw_major"),
            fw_minor: s("fw_minor"),
            sample_rate: s("sample_rate"),
            state: s("state"),
            error_count: s("error_count"),
            motor_mode: s("mode"),
            motor_command_counter: s("counter"),
            motor_setpoint: s("setpoint"),
            hip_angle: s("hip_angle"),
            hip_velocity: s("hip_velocity"),
            motor_enabled: s("enabled"),
            motor_fault: s("fault"),
            motor_watchdog_tripped: s("watchdog_tripped"),
            motor_feedback_counter: s("counter"),
        }
    }
}
