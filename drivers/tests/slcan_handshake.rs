//! `SlcanSource::start`'s handshake over a memory link, in the cases the
//! pseudo-terminal tests (transport_slcan.rs) leave out: frames instead of an
//! acknowledgement of `O`, the adapter going away mid-setup, the exact error
//! messages and the `timestamps` notes. A thread plays the adapter, answering
//! each command line as told.

use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use acc8r_proto::frame::CanFrame;
use drivers::link::{ByteLink, MemoryLink};
use drivers::transport::{SlcanConfig, SlcanSource};
use drivers::{ErrorKind, Source};

/// What the adapter does on a command (without its CR): the bytes to send
/// back, or `None` to go away.
type Answer = fn(&str) -> Option<&'static [u8]>;

const REPLY_TIMEOUT: Duration = Duration::from_millis(200);

/// A source on a memory link whose far end answers by `answer`; the thread
/// returns the command lines it received.
fn source(answer: Answer, timestamps: Option<bool>) -> (SlcanSource, JoinHandle<Vec<String>>) {
    let (host, mut adapter) = MemoryLink::pair_named("host end", "adapter end");
    let thread = std::thread::spawn(move || {
        let mut got = Vec::new();
        let mut commands = Vec::new();
        let mut buf = [0u8; 64];
        let give_up = Instant::now() + Duration::from_secs(10);
        while Instant::now() < give_up {
            let c = match adapter.read(&mut buf, Duration::from_millis(20)) {
                Ok(Some(c)) => c,
                Ok(None) => continue,
                Err(_) => break,
            };
            got.extend(&buf[..c.len]);
            while let Some(i) = got.iter().position(|&b| b == b'\r') {
                let cmd: Vec<u8> = got.drain(..=i).collect();
                let cmd = String::from_utf8_lossy(&cmd[..i]).into_owned();
                let reply = answer(&cmd);
                commands.push(cmd);
                match reply {
                    Some(bytes) => {
                        if adapter.write_all(bytes, Duration::ZERO).is_err() {
                            return commands;
                        }
                    }
                    None => return commands, // drops the end: a disconnect
                }
            }
        }
        commands
    });
    let mut config = SlcanConfig::new().expect("the ICD frame map");
    config.reply_timeout = REPLY_TIMEOUT;
    config.timestamps = timestamps;
    let src = SlcanSource::from_link(Box::new(host), config).expect("source");
    (src, thread)
}

#[test]
fn frames_instead_of_an_acknowledgement_open_the_channel() {
    fn answer(cmd: &str) -> Option<&'static [u8]> {
        Some(if cmd == "O" {
            b"t1200\rt1211AA\r"
        } else {
            b"\r"
        })
    }
    let (mut src, thread) = source(answer, None);
    src.can_tap().expect("a tap").keep_frames(10);
    let t = Instant::now();
    src.start().expect("frames count as the channel opened");
    assert!(
        t.elapsed() >= REPLY_TIMEOUT,
        "the acknowledgement was waited for"
    );
    let mut tapped = Vec::new();
    src.can_tap().expect("a tap").drain_frames(&mut tapped);
    let frames: Vec<CanFrame> = tapped.iter().map(|t| t.frame).collect();
    assert_eq!(
        frames,
        [
            CanFrame::new(0x120, &[]).expect("frame"),
            CanFrame::new(0x121, &[0xAA]).expect("frame")
        ]
    );
    assert!(tapped.iter().all(|t| t.host_time_ns.is_some()));
    // The decoder that read them is the running one: 6 + 8 bytes from `O` on.
    assert_eq!(src.line_stats().consumed, 14, "{}", src.line_stats());
    assert!(src.line_stats().is_clean(), "{}", src.line_stats());
    src.stop().expect("stop");
    drop(src);
    assert_eq!(
        thread.join().expect("adapter thread"),
        ["C", "S8", "O", "C"]
    );
}

#[test]
fn a_refusal_is_a_configuration_error_and_silence_a_timeout() {
    fn refuse_bitrate(cmd: &str) -> Option<&'static [u8]> {
        Some(if cmd == "S8" { b"\x07" } else { b"\r" })
    }
    fn silent_at_bitrate(cmd: &str) -> Option<&'static [u8]> {
        Some(if cmd == "S8" { b"" } else { b"\r" })
    }
    fn silent_at_open(cmd: &str) -> Option<&'static [u8]> {
        Some(if cmd == "O" { b"" } else { b"\r" })
    }
    let cases: [(Answer, ErrorKind, &str, &[&str]); 3] = [
        (
            refuse_bitrate,
            ErrorKind::Config,
            "SLCAN adapter host end refused S8 (1000000 bit/s): is the channel held open by another program, or is that bit rate unsupported?",
            &["C", "S8"],
        ),
        // A link has no baud rate to ask about.
        (
            silent_at_bitrate,
            ErrorKind::Timeout,
            "SLCAN adapter host end did not answer S8 within 200ms: is it an SLCAN adapter?",
            &["C", "S8"],
        ),
        (
            silent_at_open,
            ErrorKind::Timeout,
            "SLCAN adapter host end did not answer O (open the channel) within 200ms",
            &["C", "S8", "O"],
        ),
    ];
    for (answer, kind, message, commands) in cases {
        let (mut src, thread) = source(answer, None);
        let e = src.start().expect_err("a failed start");
        assert_eq!((e.kind(), e.message.as_str()), (kind, message));
        src.stop().expect("stopping a failed source is fine");
        drop(src);
        assert_eq!(thread.join().expect("adapter thread"), commands);
    }
}

#[test]
fn the_adapter_going_away_mid_setup_is_a_disconnect() {
    fn answer(cmd: &str) -> Option<&'static [u8]> {
        match cmd {
            "C" => Some(b"\x07"),
            _ => None,
        }
    }
    let (mut src, thread) = source(answer, Some(true));
    let e = src.start().expect_err("a failed start");
    assert_eq!(e.kind(), ErrorKind::Disconnected, "{e}");
    // What was learnt before is still described.
    let details = src.info().details;
    assert!(
        details.contains(&(
            "close_reply".into(),
            "refused (the channel was closed)".into()
        )),
        "{details:?}"
    );
    assert!(
        !details.iter().any(|(k, _)| k == "timestamps"),
        "{details:?}"
    );
    assert_eq!(thread.join().expect("adapter thread"), ["C", "S8"]);
}

#[test]
fn timestamp_replies_are_noted() {
    fn answer(cmd: &str) -> Option<&'static [u8]> {
        Some(if cmd.starts_with('Z') { b"" } else { b"\r" })
    }
    fn accept(_: &str) -> Option<&'static [u8]> {
        Some(b"\r")
    }
    for (answer, on, note) in [
        (answer as Answer, true, "no reply"),
        (accept, false, "off"),
        (accept, true, "on"),
    ] {
        let (mut src, thread) = source(answer, Some(on));
        src.start().expect("a timestamps reply is not needed");
        let details = src.info().details;
        assert!(
            details.contains(&("timestamps".into(), note.into())),
            "{on}: {details:?}"
        );
        assert!(
            details.contains(&("close_reply".into(), "accepted".into())),
            "{details:?}"
        );
        src.stop().expect("stop");
        drop(src);
        let z = if on { "Z1" } else { "Z0" };
        assert_eq!(
            thread.join().expect("adapter thread"),
            ["C", "S8", z, "O", "C"]
        );
    }
}
