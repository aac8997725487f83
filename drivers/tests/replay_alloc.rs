//! `candump:` replay allocates nothing per message (issue 14): after the
//! first pass over a log (buffers and queues reach their size), a second
//! pass over the same log, frame decoding and sample assembly included, is
//! watched by a counting allocator and must stay within a handful of
//! allocations (the file open and the reader's restart), not one per line.

use std::io::Write;
use std::time::Duration;

use acc8r_proto::can::CanLayout;
use drivers::replay::CandumpReplay;
use drivers::{Source, SourceEvent};

fn replay_all(src: &mut CandumpReplay) -> (usize, usize) {
    let (mut samples, mut events) = (0, 0);
    src.start().expect("the log opens");
    loop {
        match src.next_event(Duration::from_millis(10)) {
            Ok(Some(SourceEvent::EndOfStream)) | Err(_) => break,
            Ok(Some(SourceEvent::Sample(_))) => samples += 1,
            Ok(_) => {}
        }
        events += 1;
    }
    (samples, events)
}

#[test]
fn replay_allocates_nothing_per_line() {
    // The fixture log (6008 lines: ~2000 samples of three frames and
    // TIME/STATUS frames), repeated to 60 000 lines.
    let fixture = std::fs::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../fixtures/acc8r_swing.candump.log"
    ))
    .expect("fixture");
    let mut log = tempfile_in_target();
    for _ in 0..10 {
        log.1.write_all(&fixture).expect("write");
    }
    log.1.flush().expect("flush");
    let layout = CanLayout::acc8r().expect("the ICD layout");
    let mut src = CandumpReplay::new(&log.0, layout, false).expect("source");
    let (samples, _) = replay_all(&mut src);
    assert!(samples > 10_000, "{samples} samples");
    let lines = fixture.iter().filter(|&&b| b == b'\n').count() * 10;
    let info = allocation_counter::measure(|| {
        let (again, _) = replay_all(&mut src);
        assert_eq!(again, samples);
    });
    assert!(
        info.count_total < 64,
        "{} allocations replaying {lines} lines",
        info.count_total
    );
    let _ = std::fs::remove_file(&log.0);
}

/// A file under the target directory (no tempfile dependency here).
fn tempfile_in_target() -> (std::path::PathBuf, std::fs::File) {
    let dir = std::env::temp_dir();
    let path = dir.join(format!("replay_alloc_{}.log", std::process::id()));
    let f = std::fs::File::create(&path).expect("create");
    (path, f)
}
