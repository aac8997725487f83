//! Opening a source from its `--source` spec. Only this module knows the
//! backends; the rest of `rig` holds a `Box<dyn Source>`.

use crate::sim_source::MockSource;
use anyhow::{anyhow, bail, Context, Result};
use drivers::Source;
use sim::{BoardModel, ForcedParams, FreeSwingParams, MockConfig, Scenario};

use crate::cli::RecordArgs;
use crate::config::RigConfig;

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

/// The source specs this build understands, for messages.
pub const SOURCES: &str =
    "mock:free-swing, mock:forced, serial:PATH, slcan:PATH, can:IFACE, candump:FILE, mcap:FILE";

/// The link budget of an opened source, when it has a link.
pub fn link_of(info: &drivers::SourceInfo) -> Option<crate::link::Link> {
    let detail = |k: &str| {
        info.details
            .iter()
            .find(|(key, _)| key == k)
            .and_then(|(_, v)| v.parse::<f64>().ok())
    };
    match info.backend.as_str() {
        "serial" => Some(crate::link::Link::Uart {
            baud: detail("baud")?,
        }),
        "slcan" => Some(crate::link::Link::Slcan {
            baud: detail("serial_baud"),
            bitrate: detail("can_bitrate_bps")?,
        }),
        "can" => Some(crate::link::Link::Can {
            bitrate: detail("can_bitrate_bps").unwrap_or(1e6),
        }),
        _ => None,
    }
}

/// Open the source `args.source`.
pub fn open(args: &RecordArgs, rig: &RigConfig) -> Result<Opened> {
    let (backend, rest) = args.source.split_once(':').ok_or_else(|| {
        anyhow!(
            "--source {}: expected BACKEND:WHAT, e.g. mock:free-swing",
            args.source
        )
    })?;
    match backend {
        "mock" => {
            let scenario = match rest {
                "free-swing" => Scenario::FreeSwing(FreeSwingParams {
                    theta1_rad: args.theta1_deg.to_radians(),
                    psi_rad: args.psi_deg.to_radians(),
                    ..FreeSwingParams::default()
                }),
                "forced" => Scenario::Forced(ForcedParams {
                    frequency_hz: args.sine_hz,
                    amplitude_rad: args.sine_amplitude_deg.to_radians(),
                    ..ForcedParams::default()
                }),
                other => bail!(
                    "--source mock:{other}: unknown scenario; use mock:free-swing or mock:forced"
                ),
            };
            let (board, board_toml) = match &args.board {
                Some(path) => {
                    let text = std::fs::read_to_string(path)
                        .with_context(|| format!("cannot read board file {}", path.display()))?;
                    let board = BoardModel::from_toml_str(&text)
                        .map_err(|e| anyhow!("board file {}: {e}", path.display()))?;
                    (board, Some(text))
                }
                None => (BoardModel::default(), None),
            };
            let config = MockConfig {
                scenario,
                seed: args.seed,
                fs_hz: args.rate,
                geometry: rig.geometry,
                dynamics: rig.dynamics,
                board,
                duration_s: None,
                status_interval_s: Some(1.0),
            };
            let source =
                MockSource::new(&config).map_err(|e| anyhow!("--source {}: {e}", args.source))?;
            Ok(Opened {
                source: Box::new(source),
                board_toml,
                rig_toml: None,
            })
        }
        "candump" => {
            let path = std::path::Path::new(rest);
            if !path.is_file() {
                bail!(
                    "--source {}: no such candump log {}",
                    args.source,
                    path.display()
                );
            }
            let layout = acc8r_proto::can::CanLayout::acc8r()
                .map_err(|e| anyhow!("the built-in ACC8-R CAN layout is unusable: {e}"))?;
            let src = drivers::replay::CandumpReplay::new(path, layout, args.realtime)
                .map_err(|e| anyhow!("--source {}: {e}", args.source))?;
            Ok(Opened {
                source: Box::new(src),
                board_toml: None,
                rig_toml: None,
            })
        }
        "serial" | "slcan" | "can" => {
            let options = drivers::transport::TransportOptions {
                baud: args.baud,
                can_bitrate_bps: args.bitrate,
                ..drivers::transport::TransportOptions::default()
            };
            let source = drivers::transport::open(&args.source, &options)
                .map_err(|e| anyhow!("--source {}: {e}", args.source))?
                .ok_or_else(|| anyhow!("--source {}: not a transport spec", args.source))?;
            Ok(Opened {
                source,
                board_toml: None,
                rig_toml: None,
            })
        }
        "mcap" => {
            let replay =
                crate::replay::McapReplay::open(std::path::Path::new(rest), args.realtime, false)
                    .with_context(|| format!("--source {}", args.source))?;
            let rig_toml = replay.rig_toml().map(str::to_string);
            Ok(Opened {
                source: Box::new(replay),
                board_toml: None,
                rig_toml,
            })
        }
        other => bail!(
            "--source {}: unknown backend `{other}`; this build has: {SOURCES}",
            args.source
        ),
    }
}
