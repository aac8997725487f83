//! The part every link-backed source shares: a link that is opened at
//! `start` (or was given), the not-started / failed state, one read loop
//! with one timeout and disconnect mapping, and one write helper.

use std::time::{Duration, Instant};

use crate::clock::deadline_after;
use crate::link::{ByteLink, Chunk, FrameLink, FrameRead, SerialLink, SerialPortConfig};
use crate::source::{ErrorKind, SourceError, SourceEvent};
use acc8r_proto::CanFrame;

/// Opens a link at each `start`.
pub(crate) type Opener<L> = Box<dyn FnMut() -> Result<Box<L>, SourceError> + Send>;

/// A source's link and its state.
pub(crate) struct Port<L: ?Sized> {
    spec: String,
    /// `None`: the link was given and is kept across `stop`.
    opener: Option<Opener<L>>,
    link: Option<Box<L>>,
    started: bool,
    failed: Option<SourceError>,
    /// A failure the decoders have not been told of yet.
    unfinished: bool,
    /// Receive time of the latest read, for events the end of the stream reveals.
    last_time_ns: Option<u64>,
}

impl<L: ?Sized> std::fmt::Debug for Port<L> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Port")
            .field("spec", &self.spec)
            .field("given", &self.opener.is_none())
            .field("open", &self.link.is_some())
            .field("started", &self.started)
            .field("failed", &self.failed)
            .finish_non_exhaustive()
    }
}

impl<L: ?Sized> Port<L> {
    /// A link opened by `opener` at each start and closed at stop.
    pub(crate) fn opened_by(spec: String, opener: Opener<L>) -> Self {
        Self::build(spec, Some(opener), None)
    }

    /// A link given once, kept across stop and start.
    pub(crate) fn given(spec: String, link: Box<L>) -> Self {
        Self::build(spec, None, Some(link))
    }

    fn build(spec: String, opener: Option<Opener<L>>, link: Option<Box<L>>) -> Self {
        Self {
            spec,
            opener,
            link,
            started: false,
            failed: None,
            unfinished: false,
            last_time_ns: None,
        }
    }

    pub(crate) fn spec(&self) -> &str {
        &self.spec
    }

    /// (Re)opens the link and forgets an earlier failure.
    pub(crate) fn start(&mut self) -> Result<(), SourceError> {
        self.started = false;
        self.failed = None;
        self.unfinished = false;
        self.last_time_ns = None;
        if let Some(open) = self.opener.as_mut() {
            self.link = None;
            self.link = Some(open()?);
        }
        self.started = true;
        Ok(())
    }

    /// Not started any more; an opened link is closed.
    pub(crate) fn stop(&mut self) {
        self.started = false;
        if self.opener.is_some() {
            self.link = None;
        }
    }

    /// Started and not failed.
    pub(crate) fn is_open(&self) -> bool {
        self.started && self.failed.is_none()
    }

    /// The link when started and not failed, else the error to return.
    pub(crate) fn link(&mut self) -> Result<&mut L, SourceError> {
        if !self.started {
            return Err(SourceError::not_started(&self.spec));
        }
        if let Some(e) = &self.failed {
            return Err(e.clone());
        }
        self.link
            .as_deref_mut()
            .ok_or_else(|| SourceError::not_started(&self.spec))
    }

    /// The link, if there is one (for descriptions).
    pub(crate) fn link_ref(&self) -> Option<&L> {
        self.link.as_deref()
    }

    /// Records a failure: every later call returns it, until `start`.
    pub(crate) fn fail(&mut self, error: SourceError) -> SourceError {
        if self.opener.is_some() {
            self.link = None;
        }
        self.failed = Some(error.clone());
        self.unfinished = true;
        error
    }

    fn note_time(&mut self, t: Option<u64>) {
        if t.is_some() {
            self.last_time_ns = t;
        }
    }
}

impl Port<dyn ByteLink> {
    /// `backend:PATH` on the serial port of `config`, opened at each start.
    pub(crate) fn serial(backend: &str, config: &SerialPortConfig) -> Self {
        let spec = format!("{backend}:{}", config.path);
        let config = config.clone();
        Self::opened_by(
            spec,
            Box::new(move || SerialLink::open(&config).map(|l| Box::new(l) as Box<dyn ByteLink>)),
        )
    }

    /// `backend:NAME` on a given link, NAME being the link's.
    pub(crate) fn on_link(backend: &str, link: Box<dyn ByteLink>) -> Self {
        Self::given(format!("{backend}:{}", link.name()), link)
    }

    /// One read into `buf`, waiting at most `timeout`; `None` on a timeout
    /// or a failure (recorded, see [`pump`]).
    pub(crate) fn read(&mut self, buf: &mut [u8], timeout: Duration) -> Option<Chunk> {
        let result = self.link().ok()?.read(buf, timeout);
        match result {
            Ok(chunk) => {
                self.note_time(chunk.and_then(|c| c.host_time_ns));
                chunk
            }
            Err(e) => {
                self.fail(e);
                None
            }
        }
    }

    /// Writes `bytes` (`what`, for messages) within `timeout`. A timeout is
    /// reported and leaves the link open; any other failure closes it.
    pub(crate) fn write(
        &mut self,
        bytes: &[u8],
        what: &str,
        timeout: Duration,
    ) -> Result<(), SourceError> {
        match self.link()?.write_all(bytes, timeout) {
            Ok(()) => Ok(()),
            Err(e) if e.kind() == ErrorKind::Timeout => Err(SourceError::new(
                ErrorKind::Timeout,
                format!("{what} was not sent: {}", e.message),
            )),
            Err(e) => Err(self.fail(SourceError::new(
                e.kind(),
                format!("{} (sending {what})", e.message),
            ))),
        }
    }
}

impl Port<dyn FrameLink> {
    /// One receive, waiting at most `timeout`; `None` on a timeout or a
    /// failure (recorded, see [`pump`]).
    pub(crate) fn recv(&mut self, timeout: Duration) -> Option<FrameRead> {
        let result = self.link().ok()?.recv(timeout);
        match result {
            Ok(read) => {
                if let Some(FrameRead::Frame { host_time_ns, .. }) = read {
                    self.note_time(host_time_ns);
                }
                read
            }
            Err(e) => {
                self.fail(e);
                None
            }
        }
    }

    /// Sends a frame; a link gone away closes the source.
    pub(crate) fn send(&mut self, frame: &CanFrame) -> Result<(), SourceError> {
        match self.link()?.send_frame(frame) {
            Err(e) if e.kind() == ErrorKind::Disconnected => Err(self.fail(e)),
            other => other,
        }
    }
}

/// The decoding half of a link-backed source.
pub(crate) trait Front {
    /// The stream ended (the link failed): count what is cut short.
    fn finish(&mut self, host_time_ns: Option<u64>);
    /// The next decoded event.
    fn pop(&mut self) -> Option<SourceEvent>;
}

/// The decoding half of a byte-link source.
pub(crate) trait ByteFront: Front {
    /// Bytes received at `host_time_ns`.
    fn push(&mut self, bytes: &[u8], host_time_ns: Option<u64>);
}

/// [`pump`] for a byte link, reading into `buf`.
pub(crate) fn pump_bytes(
    port: &mut Port<dyn ByteLink>,
    front: &mut impl ByteFront,
    buf: &mut [u8],
    timeout: Duration,
) -> Result<Option<SourceEvent>, SourceError> {
    pump(port, front, timeout, |port, front, t| {
        if let Some(c) = port.read(buf, t) {
            front.push(&buf[..c.len], c.host_time_ns);
        }
    })
}

/// `next_event` of every link-backed source: decoded events first, then
/// reads (by `read_once`, which feeds the front) until one is decoded or
/// `timeout` passed. Not started: [`ErrorKind::NotStarted`]. After a
/// failure: what the end of the stream revealed (a packet cut short), then
/// the failure on every call.
pub(crate) fn pump<L: ?Sized, F: Front>(
    port: &mut Port<L>,
    front: &mut F,
    timeout: Duration,
    mut read_once: impl FnMut(&mut Port<L>, &mut F, Duration),
) -> Result<Option<SourceEvent>, SourceError> {
    // Read the clock only once a read is needed: most calls hand out an
    // event the previous read already decoded.
    let mut deadline = None;
    loop {
        if !port.started {
            return Err(SourceError::not_started(&port.spec));
        }
        if std::mem::take(&mut port.unfinished) {
            front.finish(port.last_time_ns);
        }
        if let Some(e) = front.pop() {
            return Ok(Some(e));
        }
        port.link()?;
        let left = match deadline {
            None => {
                deadline = Some(deadline_after(timeout));
                timeout
            }
            Some(d) => {
                let left = d.saturating_duration_since(Instant::now());
                if left.is_zero() {
                    return Ok(None);
                }
                left
            }
        };
        read_once(port, front, left);
    }
}
