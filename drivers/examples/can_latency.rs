//! Latency on a SocketCAN interface: from the kernel's receive time of the
//! frame that completes a sample (`SO_TIMESTAMPNS`, stamped when the writer's
//! frame entered the receive path; on `vcan` that is inside the writer's
//! `write`) to the moment the knee estimate of that sample is out
//! ([`CanBusSource::next_event`], the nominal conversion, then
//! [`StreamingEstimator::update`]), on the same clock (`CLOCK_REALTIME`).
//!
//! The writer is another process (the ci-vm `latency` scenario uses
//! can-utils' `canplayer` on a generated 2 kHz log); this program only reads,
//! so the writer's timing is not the reader's code:
//!
//! ```text
//! cargo build --release -p rig-drivers --example can_latency
//! target/release/examples/can_latency vcan0 --samples 20000 --warmup 1000 &
//! canplayer -I LOG vcan0=can0
//! ```
//!
//! Arguments: the interface (default `vcan0`), `--samples N` (measured
//! samples, default 20 000), `--warmup N` (samples dropped first, default
//! 1000), `--idle-s S` (stop when no sample came for S s after the first,
//! default 2). Prints one line `can_latency: …` with n, p50, p90, p99,
//! p99.9, max and min in µs, and the decoder's counts. Linux only. A plain
//! program, not a criterion bench: the figure is the tail of a per-sample
//! distribution, and it is meant to run where the interface is (the VM).

#[cfg(target_os = "linux")]
fn main() {
    use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

    use drivers::link::SocketCanConfig;
    use drivers::transport::{CanBusConfig, CanBusSource};
    use drivers::{Source, SourceEvent};
    use estimator::{EstimatorConfig, Geometry, KneeEstimator, StreamingEstimator};

    let mut iface = "vcan0".to_owned();
    let (mut samples, mut warmup, mut idle_s) = (20_000usize, 1_000usize, 2.0f64);
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut i = 0;
    while i < args.len() {
        let value = args.get(i + 1).map(String::as_str).unwrap_or("");
        let bad = |what: &str| -> ! {
            eprintln!("can_latency: {} needs {what}, got `{value}`", args[i]);
            std::process::exit(2)
        };
        match args[i].as_str() {
            "--samples" => samples = value.parse().unwrap_or_else(|_| bad("a count")),
            "--warmup" => warmup = value.parse().unwrap_or_else(|_| bad("a count")),
            "--idle-s" => idle_s = value.parse().unwrap_or_else(|_| bad("seconds")),
            "--bench" => {
                i += 1;
                continue;
            }
            other if !other.starts_with('-') => {
                iface = other.to_owned();
                i += 1;
                continue;
            }
            other => {
                eprintln!("can_latency: unknown argument {other}");
                std::process::exit(2)
            }
        }
        i += 2;
    }
    let config = CanBusConfig::new().unwrap_or_else(|e| fail(&e.to_string()));
    let mut source = CanBusSource::socketcan(SocketCanConfig::new(&iface), config)
        .unwrap_or_else(|e| fail(&e.to_string()));
    source.start().unwrap_or_else(|e| fail(&e.to_string()));
    let mut est = StreamingEstimator::new(KneeEstimator::new(
        Geometry::nominal(),
        EstimatorConfig::default(),
    ));
    let mut lat_us = Vec::with_capacity(samples);
    let (mut seen, mut valid, mut untimed) = (0usize, 0usize, 0usize);
    let mut last = None::<Instant>;
    while lat_us.len() < samples {
        match source.next_event(Duration::from_millis(200)) {
            Ok(Some(SourceEvent::Sample(s))) => {
                let out = est.update(&s.raw.to_accel_nominal());
                let now_ns = SystemTime::now()
                    .duration_since(UNIX_EPOCH)
                    .map_or(0, |d| d.as_nanos() as u64);
                last = Some(Instant::now());
                seen += 1;
                valid += usize::from(out.estimate.valid_psi_rad().is_some());
                if seen <= warmup {
                    continue;
                }
                match s.host_time_ns {
                    Some(t) => lat_us.push((now_ns as f64 - t as f64) * 1e-3),
                    None => untimed += 1,
                }
            }
            Ok(Some(SourceEvent::EndOfStream)) => break,
            Ok(_) => {}
            Err(e) => fail(&e.to_string()),
        }
        if last.is_some_and(|t| t.elapsed().as_secs_f64() > idle_s) {
            break;
        }
    }
    let stats = source.stats().to_string();
    let _ = source.stop();
    lat_us.sort_by(f64::total_cmp);
    let p = |q: f64| -> f64 {
        if lat_us.is_empty() {
            return f64::NAN;
        }
        let rank = (q / 100.0 * (lat_us.len() - 1) as f64).round() as usize;
        lat_us[rank.min(lat_us.len() - 1)]
    };
    println!(
        "can_latency: {iface}: n {} (after {warmup} warm-up; {seen} samples, {valid} valid estimates, {untimed} without a kernel time), kernel receive time of the last frame -> estimate out: p50 {:.1} p90 {:.1} p99 {:.1} p99.9 {:.1} max {:.1} min {:.1} us; decoder: {stats}",
        lat_us.len(),
        p(50.0),
        p(90.0),
        p(99.0),
        p(99.9),
        lat_us.last().copied().unwrap_or(f64::NAN),
        lat_us.first().copied().unwrap_or(f64::NAN),
    );
}

#[cfg(target_os = "linux")]
fn fail(msg: &str) -> ! {
    eprintln!("can_latency: {msg}");
    std::process::exit(1)
}

#[cfg(not(target_os = "linux"))]
fn main() {
    eprintln!("can_latency: SocketCAN exists only on Linux");
    std::process::exit(1)
}
