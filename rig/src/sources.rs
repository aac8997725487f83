//! Opening a source from its [`SourceSpec`]. Only this module knows the
//! backends; the rest of `rig` holds a `Box<dyn Source>`. Also the simulated
//! rig's configuration ([`sim_config`]), shared with `rig mock-board`.

use anyhow::{anyhow, bail, Context, Result};
use drivers::Source;
use sim::{BoardModel, MockConfig};

use crate::config::{load_board, RigConfig};
use crate::spec::{SimSpec, SourceSpec};

/// An opened source and what the recording must keep about how it was made.
#[allow(missing_debug_implementations)]
pub struct Opened {
    /// The source.
    pub source: Box<dyn Source>,
    /// Board file text (simulated sources given `--board`).
    pub board_toml: Option<String>,
    /// The rig file the source itself carries (a replayed recording's), used when
    /// `--rig` is not given.
    pub rig_toml: Option<String>,
}

impl Opened {
    fn plain(source: Box<dyn Source>) -> Self {
        Self {
            source,
            board_toml: None,
            rig_toml: None,
        }
    }
}

/// The simulation `sim` describes on the rig `rig` (geometry, dynamics),
/// with the board file's text when one was given. Endless, with a STATUS
/// heartbeat once a second like the board.
pub fn sim_config(sim: &SimSpec, rig: &RigConfig) -> Result<(MockConfig, Option<String>)> {
    let (board, board_toml) = match &sim.board {
        Some(path) => {
            let (board, text) = load_board(path)?;
            (board, Some(text))
        }
        None => (BoardModel::default(), None),
    };
    let config = MockConfig {
        scenario: sim.scenario,
        seed: sim.seed,
        fs_hz: sim.rate_hz,
        geometry: rig.geometry,
        dynamics: rig.dynamics,
        board,
        duration_s: None,
        status_interval_s: Some(1.0),
    };
    Ok((config, board_toml))
}

/// Opens (does not start) the source `spec` on the rig `rig`.
pub fn open(spec: &SourceSpec, rig: &RigConfig) -> Result<Opened> {
    match spec {
        SourceSpec::Mock(sim) => {
            let (config, board_toml) = sim_config(sim, rig)?;
            let source = crate::sim_source::open(&config, sim.link, sim.faults)
                .map_err(|e| anyhow!("--source {spec}: {e}"))?;
            Ok(Opened {
                board_toml,
                ..Opened::plain(source)
            })
        }
        SourceSpec::Candump { path, realtime } => {
            if path.is_dir() {
                bail!(
                    "--source {spec}: {} is a directory, not a candump log",
                    path.display()
                );
            }
            if !path.is_file() {
                bail!("--source {spec}: no such candump log {}", path.display());
            }
            let layout = acc8r_proto::can::CanLayout::acc8r()
                .map_err(|e| anyhow!("the built-in ACC8-R CAN layout is unusable: {e}"))?;
            let src = drivers::replay::CandumpReplay::new(path, layout, *realtime)
                .map_err(|e| anyhow!("--source {spec}: {e}"))?;
            Ok(Opened::plain(Box::new(src)))
        }
        SourceSpec::Serial { baud, .. } => transport(spec, Some(*baud), None),
        SourceSpec::Slcan {
            baud, bitrate_bps, ..
        } => transport(spec, Some(*baud), Some(*bitrate_bps)),
        SourceSpec::Can { .. } => transport(spec, None, None),
        SourceSpec::Mcap { path, realtime } => {
            let replay = crate::replay::McapReplay::open(path, *realtime, false)
                .with_context(|| format!("--source {spec}"))?;
            let rig_toml = replay.rig_toml().map(str::to_string);
            Ok(Opened {
                rig_toml,
                ..Opened::plain(Box::new(replay))
            })
        }
    }
}

/// A transport source (`serial:`, `slcan:`, `can:`) with its link parameters.
fn transport(spec: &SourceSpec, baud: Option<u32>, bitrate_bps: Option<u32>) -> Result<Opened> {
    let defaults = drivers::transport::TransportOptions::default();
    let options = drivers::transport::TransportOptions {
        baud,
        can_bitrate_bps: bitrate_bps.unwrap_or(defaults.can_bitrate_bps),
        ..defaults
    };
    let src = drivers::transport::open(&spec.to_string(), &options)
        .map_err(|e| anyhow!("--source {spec}: {e}"))?
        .ok_or_else(|| anyhow!("--source {spec}: not a transport spec"))?;
    Ok(Opened::plain(src))
}
