//! `rig calibrate`: a recording of rest poses (and a free swing) into a
//! calibration file, with the calibration report: per-channel parameters
//! with their uncertainties, residuals per pose, the swing's site geometry,
//! and with `--check` the knee accuracy of a separate recording before and
//! after. The fits are in the `calib` crate; the procedure and what cannot
//! be separated in docs/calibration.md.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{anyhow, bail, Context, Result};
use calib::{
    assemble, check_residuals, find_poses, fit_static, fit_swing, Calibration, FitConfig, Poses,
    Provenance, RestConfig, StaticFit, SwingConfig, SwingFit, Used,
};
use estimator::angle::wrap_pi;
use estimator::{Geometry, G_MPS2, N_CHANNELS};
use serde_json::json;

use crate::calfile::{self, Loaded};
use crate::cli::CalibrateArgs;
use crate::commands::{raw_samples, recording_rig};
use crate::config::RigConfig;
use crate::output;
use crate::pipeline;
use crate::recording::{self, Recording, RunMeta};
use crate::validate::{validate, ValidationOptions};
use crate::verdict::Outcome;

/// A recording read for calibration.
struct Run {
    name: String,
    sha256: String,
    meta: RunMeta,
    rec: Recording,
    rig: RigConfig,
    raw: Vec<acc8r_proto::RawSample>,
    board: String,
    config: estimator::EstimatorConfig,
}

impl Run {
    fn read(path: &Path, rig_path: Option<&Path>) -> Result<Self> {
        let name = path.display().to_string();
        let bytes = std::fs::read(path).with_context(|| format!("cannot read recording {name}"))?;
        let rec = recording::read_recording_bytes(&bytes, &name, false)?;
        let meta = RunMeta::from_recording(&rec, &name)?;
        let (rig, _, config) = recording_rig(&meta, &name, rig_path)?;
        let raw = raw_samples(&rec, &name)?;
        Ok(Self {
            sha256: calfile::sha256_hex(&bytes),
            board: calfile::recording_board(&meta),
            name,
            meta,
            rec,
            rig,
            raw,
            config,
        })
    }

    /// The samples as calibration sees them, with the drive's hip angle
    /// (the latest feedback logged at or before each sample) when recorded.
    fn samples(&self) -> Vec<calib::Sample> {
        let t0 = self.raw.first().map_or(0, |r| r.board_time_us);
        let fb = &self.rec.drive_feedback;
        let mut k = 0;
        self.rec
            .samples
            .iter()
            .zip(&self.raw)
            .map(|((log_ns, _), r)| {
                while k + 1 < fb.len() && fb[k + 1].0 <= *log_ns {
                    k += 1;
                }
                let hip_rad = fb
                    .get(k)
                    .filter(|(t, _)| *t <= *log_ns)
                    .map(|(_, m)| m.hip_angle_rad);
                let a = r.to_accel_nominal();
                calib::Sample {
                    t_s: r.board_time_us.saturating_sub(t0) as f64 * 1e-6,
                    accel_mps2: a.accel_mps2,
                    overrange: a.overrange,
                    resolver_rad: (!r.resolver_fault()).then(|| r.resolver_raw_rad()),
                    hip_rad,
                }
            })
            .collect()
    }

    fn used(&self, role: &str) -> Used {
        Used {
            file: self.name.clone(),
            sha256: self.sha256.clone(),
            role: role.into(),
        }
    }

    /// Refuses a recording of another board or rig than `first`'s.
    fn same_board_as(&self, first: &Run, what: &str) -> Result<()> {
        if self.board != first.board {
            bail!(
                "{what} {} is of another board ({}) than {} ({}): calibrate with recordings of one board",
                self.name,
                self.board,
                first.name,
                first.board
            );
        }
        if calib::rig_identity(&self.rig.geometry) != calib::rig_identity(&first.rig.geometry) {
            bail!(
                "{what} {} is of another rig ({}) than {} ({})",
                self.name,
                calib::rig_identity(&self.rig.geometry),
                first.name,
                calib::rig_identity(&first.rig.geometry)
            );
        }
        Ok(())
    }
}

/// Knee accuracy of a run: `(low-pass rms, raw rms)` after delay
/// compensation, rad, and the fraction of samples excluded.
#[derive(Debug, Clone, Copy, serde::Serialize)]
struct Accuracy {
    lowpass_rms_rad: Option<f64>,
    raw_rms_rad: Option<f64>,
    excluded_fraction: f64,
}

fn accuracy(run: &Run, cal: Option<&calfile::Applied>) -> Accuracy {
    let r = pipeline::analyze_raw_with(
        &run.raw,
        run.rig.geometry,
        run.config,
        &run.meta.phases,
        cal,
    );
    let v = validate(
        &r.t_s,
        &r.estimates,
        &r.reference_rad,
        &run.meta.phases,
        &ValidationOptions::default(),
    );
    Accuracy {
        lowpass_rms_rad: v.aligned.lowpass.map(|s| s.rms),
        raw_rms_rad: v.aligned.raw.map(|s| s.rms),
        excluded_fraction: v.excluded as f64 / v.total.max(1) as f64,
    }
}

/// UTC now, ISO 8601 (civil date from days since the epoch).
fn utc_now() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let (days, rem) = ((secs / 86_400) as i64, secs % 86_400);
    // Howard Hinnant's days_from_civil inverse.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

fn mg(x_mps2: f64) -> f64 {
    x_mps2 / G_MPS2 * 1e3
}

fn pose_report(out: &mut String, poses: &Poses, fit: Option<&StaticFit>) {
    let _ = writeln!(
        out,
        "  pose   from–to [s]     θ1 [°]    ψ raw [°]  rms residual [mg]  max [mg]"
    );
    for (i, p) in poses.poses.iter().enumerate() {
        let (th1, rms, max) = match fit {
            Some(f) => {
                let r = &f.residuals_mps2[i];
                let rms = (r.iter().map(|x| x * x).sum::<f64>() / N_CHANNELS as f64).sqrt();
                let max = r.iter().fold(0.0f64, |m, x| m.max(x.abs()));
                (
                    format!("{:8.2}", f.theta1_rad[i].to_degrees()),
                    format!("{:10.4}", mg(rms)),
                    format!("{:9.4}", mg(max)),
                )
            }
            None => ("       -".into(), "         -".into(), "        -".into()),
        };
        let _ = writeln!(
            out,
            "  {:>4}  {:6.2}–{:<6.2}  {th1}  {:9.2}  {rms}         {max}",
            p.number,
            p.start_s,
            p.end_s,
            wrap_pi(p.resolver_rad).to_degrees()
        );
    }
    for r in &poses.rejected {
        let _ = writeln!(
            out,
            "  not a pose: {:.2}–{:.2} s: {}",
            r.start_s, r.end_s, r.reason
        );
    }
}

fn channel_report(out: &mut String, cal: &Calibration) {
    let _ = writeln!(
        out,
        "  channel   bias [mg] ± σ           gain ± σ                 misalignment [°] ± σ"
    );
    for (i, c) in cal.channels.to_array().iter().enumerate() {
        let _ = writeln!(
            out,
            "  a{}       {:+9.4} ± {:.4}    {:.6} ± {:.6}     {:+8.4} ± {:.4}",
            i + 1,
            mg(c.bias_mps2),
            mg(c.bias_sigma_mps2),
            c.gain,
            c.gain_sigma,
            c.misalignment_rad.to_degrees(),
            c.misalignment_sigma_rad.to_degrees()
        );
    }
    let _ = writeln!(
        out,
        "  resolver zero offset {:.6} rad ({:.4}°) ± {:.2e} rad",
        cal.resolver_zero_offset_rad,
        cal.resolver_zero_offset_rad.to_degrees(),
        cal.provenance.resolver_zero_sigma_rad
    );
}

fn site_report(out: &mut String, cal: &Calibration, swing: Option<&SwingFit>, nominal: &Geometry) {
    let Some(s) = swing else {
        let _ = writeln!(
            out,
            "  sites: the rig file's distances, no offsets (no --swing: static poses cannot see the geometry)"
        );
        return;
    };
    let _ = writeln!(
        out,
        "  swing: {} samples, channel delay {:.3} ms, rms residual {:.4} m/s², upper bar turned {:+.4}° ± {:.4}° from the static gauge",
        s.samples,
        s.delay_s * 1e3,
        s.rms_residual_mps2,
        s.upper_rotation_rad.to_degrees(),
        s.upper_rotation_sigma_rad.to_degrees()
    );
    let _ = writeln!(
        out,
        "  site   distance [mm] ± σ     (rig file)   offset [mm] ± σ"
    );
    for (i, site) in cal.sites.to_array().iter().enumerate() {
        let _ = writeln!(
            out,
            "  s{}     {:8.3} ± {:.3}    ({:7.3})    {:+7.3} ± {:.3}",
            i + 1,
            site.distance_m * 1e3,
            site.distance_sigma_m * 1e3,
            nominal.site_distance_m(estimator::Site::ALL[i]) * 1e3,
            site.offset_m * 1e3,
            site.offset_sigma_m * 1e3
        );
    }
}

fn deg(x: Option<f64>) -> String {
    x.map_or("-".into(), |v| format!("{:.3}°", v.to_degrees()))
}

/// `rig calibrate`.
pub fn calibrate_cmd(args: &CalibrateArgs) -> Result<Outcome> {
    let mut inputs: Vec<output::Named<'_>> = vec![("the input".into(), args.input.as_path())];
    inputs.extend(args.swing.as_deref().map(|p| ("--swing".to_string(), p)));
    inputs.extend(args.rig.as_deref().map(|p| ("--rig".to_string(), p)));
    inputs.extend(args.check.as_deref().map(|p| ("--check".to_string(), p)));
    let mut outputs: Vec<output::Named<'_>> = vec![("--out".into(), args.out.as_path())];
    outputs.extend(args.json.as_deref().map(|p| ("--json".to_string(), p)));
    output::refuse_same_files(&inputs, &outputs)?;

    let stat = Run::read(&args.input, args.rig.as_deref())?;
    let nominal = stat.rig.geometry;
    let poses = find_poses(&stat.samples(), &RestConfig::default());
    let fit_cfg = FitConfig::default();
    let mut text = String::new();
    let _ = writeln!(
        text,
        "calibration of {} on the rig {}",
        stat.board,
        calib::rig_identity(&nominal)
    );
    let _ = writeln!(
        text,
        "  static: {} (sha256 {}), {} rest poses found",
        stat.name,
        &stat.sha256[..16],
        poses.poses.len()
    );
    let fit = match fit_static(&poses.poses, &fit_cfg) {
        Ok(f) => f,
        Err(e) => {
            pose_report(&mut text, &poses, None);
            output::print(&text)?;
            return Err(anyhow!("{}: {e}", stat.name));
        }
    };
    let _ = writeln!(
        text,
        "  static fit: {} iterations, rms residual {:.4} mg, {} degrees of freedom, condition number {:.0}; hip angles {}",
        fit.iterations,
        mg(fit.rms_residual_mps2),
        fit.dof,
        fit.condition,
        if fit.hip_from_feedback { "from the drive" } else { "fitted (no drive feedback)" }
    );
    pose_report(&mut text, &poses, Some(&fit));
    let mut refusals: Vec<String> = Vec::new();
    if let Err(e) = check_residuals(&fit, &poses.poses, &fit_cfg) {
        refusals.push(e.to_string());
    }
    let mut provenance = Provenance::new(
        utc_now(),
        format!("rig {}", env!("CARGO_PKG_VERSION")),
        vec![stat.used("static")],
    );
    let swing = match &args.swing {
        None => None,
        Some(path) => {
            let run = Run::read(path, args.rig.as_deref())?;
            run.same_board_as(&stat, "--swing")?;
            provenance.recordings.push(run.used("swing"));
            let defaults = SwingConfig::default();
            let cfg = SwingConfig {
                max_rms_residual_mps2: if args.force {
                    f64::INFINITY
                } else {
                    defaults.max_rms_residual_mps2
                },
                ..defaults
            };
            let s = fit_swing(
                &run.samples(),
                &fit.channels,
                fit.resolver_zero_rad,
                &nominal,
                &cfg,
            )
            .map_err(|e| anyhow!("--swing {}: {e}", run.name))?;
            if s.rms_residual_mps2 > defaults.max_rms_residual_mps2 {
                refusals.push(format!(
                    "the swing fit's rms residual {:.4} m/s² exceeds {:.4} m/s²",
                    s.rms_residual_mps2, defaults.max_rms_residual_mps2
                ));
            }
            Some(s)
        }
    };
    provenance.forced = args.force && !refusals.is_empty();
    let cal = assemble(&nominal, &stat.board, &fit, swing.as_ref(), provenance);
    // What is written must read back.
    let toml_text = cal.to_toml()?;
    let back = Calibration::parse(&toml_text, &args.out.display().to_string())?;
    channel_report(&mut text, &back);
    site_report(&mut text, &back, swing.as_ref(), &nominal);
    let _ = writeln!(text, "  gauge: {}", back.provenance.gauge);

    let mut check_json = serde_json::Value::Null;
    if let Some(path) = &args.check {
        let run = Run::read(path, args.rig.as_deref())?;
        run.same_board_as(&stat, "--check")?;
        let loaded = Loaded {
            cal: back.clone(),
            text: toml_text.clone(),
            origin: args.out.display().to_string(),
            sha256: calfile::sha256_hex(toml_text.as_bytes()),
        };
        let applied = loaded.applied(&run.board, &run.rig.geometry)?;
        let before = accuracy(&run, None);
        let after = accuracy(&run, Some(&applied));
        let _ = writeln!(
            text,
            "  check {}: knee error after delay compensation, low-pass rms {} before, {} after; raw rms {} before, {} after; samples excluded {:.1} % before, {:.1} % after",
            run.name,
            deg(before.lowpass_rms_rad),
            deg(after.lowpass_rms_rad),
            deg(before.raw_rms_rad),
            deg(after.raw_rms_rad),
            before.excluded_fraction * 100.0,
            after.excluded_fraction * 100.0
        );
        check_json = json!({ "input": run.name, "before": before, "after": after });
    }
    let refused = !refusals.is_empty() && !args.force;
    for r in &refusals {
        let _ = writeln!(
            text,
            "  {}: {r}",
            if args.force {
                "WARNING (kept with --force)"
            } else {
                "REFUSED"
            }
        );
    }
    if let Some(json_path) = &args.json {
        let doc = json!({
            "calibration": &back,
            "poses": &poses,
            "static_fit": &fit,
            "swing_fit": &swing,
            "check": check_json,
            "refused": refused,
            "refusals": refusals,
        });
        output::write_whole(json_path, &(serde_json::to_string_pretty(&doc)? + "\n"))?;
    }
    if refused {
        let _ = writeln!(
            text,
            "  not written: residuals beyond the limits (--force keeps it)"
        );
        output::print(&text)?;
        return Ok(Outcome::DataQualityFailed);
    }
    output::write_whole(&args.out, &toml_text)?;
    let _ = writeln!(text, "  written to {}", args.out.display());
    output::print(&text)?;
    Ok(Outcome::Ok)
}
