//! In-memory links: a byte duplex ([`MemoryLink`]) and a CAN bus of two
//! nodes ([`MemoryFrameLink`]), for tests that play the board or the
//! adapter themselves, in a thread or between reads. (The simulated rig uses
//! links of its own, in `rig::sim_source`, that follow its simulated clock.)
//!
//! [`MemoryLink::pair`] gives two ends; each reads what the other wrote, in
//! order, through an unbounded buffer (writes never block). Dropping one end
//! closes it: the other reads what is still buffered, then gets
//! [`ErrorKind::Disconnected`], and its writes fail the same way. Both ends
//! may live in one thread (write, then read) or in two.
//!
//! Receive times come from the end's [`Clock`], the host clock unless
//! [`MemoryLink::with_clock`] gives another (or one that says `None`).
//!
//! ```
//! use std::time::Duration;
//! use drivers::link::{ByteLink, MemoryLink};
//!
//! let (mut host, mut board) = MemoryLink::pair();
//! board.write_all(b"\x00abc", Duration::ZERO)?;
//! let mut buf = [0u8; 16];
//! let chunk = host.read(&mut buf, Duration::ZERO)?.expect("bytes");
//! assert_eq!(&buf[..chunk.len], b"\x00abc");
//! drop(board);
//! assert_eq!(host.read(&mut buf, Duration::ZERO).unwrap_err().kind(), drivers::ErrorKind::Disconnected);
//! # Ok::<(), drivers::SourceError>(())
//! ```

use std::collections::VecDeque;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use super::{host_clock, ByteLink, CanFrameSink, Chunk, Clock, FrameLink, FrameRead};
use crate::clock::deadline_after;
use crate::source::{ErrorKind, SourceError};
use acc8r_proto::CanFrame;

/// One direction of a duplex: a queue with a writer and a reader that may go away.
#[derive(Debug)]
struct Pipe<T> {
    state: Mutex<PipeState<T>>,
    ready: Condvar,
}

#[derive(Debug)]
struct PipeState<T> {
    items: VecDeque<T>,
    writer_gone: bool,
    reader_gone: bool,
}

/// The far end closed.
struct Closed;

impl<T> Pipe<T> {
    fn new() -> Arc<Self> {
        Arc::new(Self {
            state: Mutex::new(PipeState {
                items: VecDeque::new(),
                writer_gone: false,
                reader_gone: false,
            }),
            ready: Condvar::new(),
        })
    }

    fn lock(&self) -> MutexGuard<'_, PipeState<T>> {
        // A panic elsewhere cannot leave the queue inconsistent: keep going.
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn put(&self, items: impl IntoIterator<Item = T>) -> Result<(), Closed> {
        let mut s = self.lock();
        if s.reader_gone {
            return Err(Closed);
        }
        s.items.extend(items);
        drop(s);
        self.ready.notify_all();
        Ok(())
    }

    /// Waits until an item is there (then `take` takes what it wants), the
    /// writer is gone with nothing left (`Err`), or `timeout` passed (`Ok(None)`).
    fn take<R>(
        &self,
        timeout: Duration,
        take: impl FnOnce(&mut VecDeque<T>) -> R,
    ) -> Result<Option<R>, Closed> {
        let deadline = deadline_after(timeout);
        let mut s = self.lock();
        loop {
            if !s.items.is_empty() {
                return Ok(Some(take(&mut s.items)));
            }
            if s.writer_gone {
                return Err(Closed);
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            s = self
                .ready
                .wait_timeout(s, left)
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
    }

    fn close_writer(&self) {
        self.lock().writer_gone = true;
        self.ready.notify_all();
    }

    fn close_reader(&self) {
        let mut s = self.lock();
        s.reader_gone = true;
        s.items.clear();
    }
}

/// One end of a duplex: reads `rx`, writes `tx`; dropping it closes both.
#[derive(Debug)]
struct End<T> {
    rx: Arc<Pipe<T>>,
    tx: Arc<Pipe<T>>,
}

impl<T> End<T> {
    fn pair() -> (Self, Self) {
        let (a, b) = (Pipe::new(), Pipe::new());
        (
            End {
                rx: a.clone(),
                tx: b.clone(),
            },
            End { rx: b, tx: a },
        )
    }
}

impl<T> Drop for End<T> {
    fn drop(&mut self) {
        self.tx.close_writer();
        self.rx.close_reader();
    }
}

fn closed(name: &str, doing: &str) -> SourceError {
    SourceError::new(
        ErrorKind::Disconnected,
        format!("{name} disconnected while {doing}: the other end closed"),
    )
}

/// One end of an in-memory duplex carrying `T`s: [`MemoryLink`] (bytes) or
/// [`MemoryFrameLink`] (CAN frames). See the [module docs](self).
pub struct MemoryEnd<T> {
    name: String,
    end: End<T>,
    clock: Clock,
}

/// One end of an in-memory byte duplex: a [`ByteLink`].
pub type MemoryLink = MemoryEnd<u8>;

/// One node of an in-memory CAN bus of two: a [`FrameLink`]. Each node
/// receives what the other sent, in order (and not its own frames, as on
/// SocketCAN); `None` stands for something that is no classic CAN frame
/// ([`MemoryFrameLink::send_unreadable`]).
pub type MemoryFrameLink = MemoryEnd<Option<CanFrame>>;

impl<T> std::fmt::Debug for MemoryEnd<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MemoryEnd")
            .field("name", &self.name)
            .finish_non_exhaustive()
    }
}

impl<T> MemoryEnd<T> {
    /// Two connected ends, named `memory link a` and `memory link b`.
    pub fn pair() -> (Self, Self) {
        Self::pair_named("memory link a", "memory link b")
    }

    /// Two connected ends with the given names (for messages).
    pub fn pair_named(a: &str, b: &str) -> (Self, Self) {
        let (ea, eb) = End::pair();
        let end = |name: &str, end| MemoryEnd {
            name: name.to_owned(),
            end,
            clock: host_clock(),
        };
        (end(a, ea), end(b, eb))
    }

    /// This end with `clock` for its receive times.
    pub fn with_clock(mut self, clock: impl FnMut() -> Option<u64> + Send + 'static) -> Self {
        self.clock = Box::new(clock);
        self
    }

    fn put(&self, items: impl IntoIterator<Item = T>) -> Result<(), SourceError> {
        self.end
            .tx
            .put(items)
            .map_err(|Closed| closed(&self.name, "writing"))
    }
}

impl ByteLink for MemoryLink {
    fn read(&mut self, buf: &mut [u8], timeout: Duration) -> Result<Option<Chunk>, SourceError> {
        let got = self.end.rx.take(timeout, |q| {
            let n = buf.len().min(q.len());
            for (dst, src) in buf.iter_mut().zip(q.drain(..n)) {
                *dst = src;
            }
            n
        });
        match got {
            Ok(Some(len)) if len > 0 => Ok(Some(Chunk {
                len,
                host_time_ns: (self.clock)(),
            })),
            Ok(_) => Ok(None),
            Err(Closed) => Err(closed(&self.name, "reading")),
        }
    }

    fn write_all(&mut self, bytes: &[u8], _timeout: Duration) -> Result<(), SourceError> {
        self.put(bytes.iter().copied())
    }

    fn name(&self) -> &str {
        &self.name
    }
}

impl MemoryFrameLink {
    /// Puts something on the bus that the other node cannot read as a
    /// classic CAN frame (as a CAN FD frame reaching a classic socket): it
    /// receives [`FrameRead::Unreadable`].
    pub fn send_unreadable(&mut self) -> Result<(), SourceError> {
        self.put([None])
    }
}

impl CanFrameSink for MemoryFrameLink {
    fn send_frame(&mut self, frame: &CanFrame) -> Result<(), SourceError> {
        self.put([Some(*frame)])
    }
}

impl FrameLink for MemoryFrameLink {
    fn recv(&mut self, timeout: Duration) -> Result<Option<FrameRead>, SourceError> {
        // `take` runs only on a non-empty queue: `None` here is an unreadable item.
        match self.end.rx.take(timeout, |q| q.pop_front().flatten()) {
            Ok(Some(frame)) => {
                let host_time_ns = (self.clock)();
                Ok(Some(match frame {
                    Some(frame) => FrameRead::Frame {
                        frame,
                        host_time_ns,
                    },
                    None => FrameRead::Unreadable { host_time_ns },
                }))
            }
            Ok(None) => Ok(None),
            Err(Closed) => Err(closed(&self.name, "receiving")),
        }
    }

    fn name(&self) -> &str {
        &self.name
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bytes_cross_in_order_and_a_close_is_a_disconnect() {
        let (mut a, b) = MemoryLink::pair();
        let mut b = b.with_clock(|| Some(42));
        a.write_all(b"hello", Duration::ZERO).expect("write");
        a.write_all(b" world", Duration::ZERO).expect("write");
        let mut buf = [0u8; 4];
        let mut got: Vec<u8> = Vec::new();
        while let Some(c) = b.read(&mut buf, Duration::ZERO).expect("read") {
            assert_eq!(c.host_time_ns, Some(42));
            got.extend(&buf[..c.len]);
        }
        assert_eq!(got, b"hello world");
        // Nothing there: a timeout of about the time asked.
        let t = Instant::now();
        assert_eq!(b.read(&mut buf, Duration::from_millis(30)), Ok(None));
        assert!(t.elapsed() >= Duration::from_millis(29));
        // What is buffered when an end closes is still read, then the disconnect.
        b.write_all(b"x", Duration::ZERO).expect("write");
        a.write_all(b"bye", Duration::ZERO).expect("write");
        drop(a);
        let c = b
            .read(&mut buf, Duration::ZERO)
            .expect("read")
            .expect("bytes");
        assert_eq!(&buf[..c.len], b"bye");
        let e = b.read(&mut buf, Duration::ZERO).expect_err("closed");
        assert_eq!(e.kind(), ErrorKind::Disconnected);
        assert!(e.message.contains("memory link b"), "{e}");
        assert_eq!(
            b.write_all(b"y", Duration::ZERO).map_err(|e| e.kind()),
            Err(ErrorKind::Disconnected)
        );
    }

    #[test]
    fn a_reader_in_another_thread_wakes_for_the_first_byte() {
        let (mut a, mut b) = MemoryLink::pair();
        let t = std::thread::spawn(move || {
            let mut buf = [0u8; 8];
            b.read(&mut buf, Duration::from_secs(5))
                .map(|c| c.map(|c| buf[..c.len].to_vec()))
        });
        std::thread::sleep(Duration::from_millis(20));
        a.write_all(b"z", Duration::ZERO).expect("write");
        let got = t.join().expect("thread").expect("read");
        assert_eq!(got.as_deref(), Some(&b"z"[..]));
    }

    #[test]
    fn frames_cross_and_unreadable_items_are_marked() {
        let (mut a, b) = MemoryFrameLink::pair();
        let mut b = b.with_clock(|| None);
        let f = CanFrame::new(0x120, &[1, 2, 3]).expect("frame");
        a.send_frame(&f).expect("send");
        a.send_unreadable().expect("send");
        assert_eq!(
            b.recv(Duration::ZERO),
            Ok(Some(FrameRead::Frame {
                frame: f,
                host_time_ns: None
            }))
        );
        assert_eq!(
            b.recv(Duration::ZERO),
            Ok(Some(FrameRead::Unreadable { host_time_ns: None }))
        );
        assert_eq!(b.recv(Duration::ZERO), Ok(None));
        drop(a);
        assert_eq!(
            b.recv(Duration::ZERO).map_err(|e| e.kind()),
            Err(ErrorKind::Disconnected)
        );
        assert_eq!(
            b.send_frame(&f).map_err(|e| e.kind()),
            Err(ErrorKind::Disconnected)
        );
    }
}
