//! The decoders' queued form, written once: `push` is the callback form
//! `push_with` into the decoder's own queue, `poll` takes from the queue,
//! `finish` is `finish_with` into it. So both forms give exactly the same
//! events, in the same order. The callback forms hand out anything still
//! queued first, so the forms may be mixed.
//!
//! [`ByteDecoder`] is the common shape of the three byte-stream decoders
//! ([`UartDecoder`](crate::UartDecoder), [`SlcanDecoder`](crate::SlcanDecoder),
//! [`CandumpReader`](crate::CandumpReader)), for code that drives any of them
//! (the fuzz entry points, the property tests).

use crate::stats::DecodeStats;

/// A byte-stream decoder in both forms. Each method is the decoder's own
/// method of that name.
pub trait ByteDecoder {
    /// What it hands out.
    type Event;
    /// Feeds the next bytes; the events wait for [`poll`](Self::poll).
    fn push(&mut self, bytes: &[u8]);
    /// The next event in stream order.
    fn poll(&mut self) -> Option<Self::Event>;
    /// Ends the stream; the last events wait for [`poll`](Self::poll).
    fn finish(&mut self);
    /// Feeds the next bytes, handing each event to `out` (the hot path).
    fn push_with(&mut self, bytes: &[u8], out: &mut impl FnMut(Self::Event));
    /// Ends the stream, handing the last events to `out`.
    fn finish_with(&mut self, out: &mut impl FnMut(Self::Event));
    /// Totals so far.
    fn stats(&self) -> &DecodeStats;
}

/// Decodes a whole stream with the callback form, then `finish_with`: every
/// event and the totals (the modules' `decode_all` / `read_all`).
pub(crate) fn decode_whole<D: ByteDecoder>(mut d: D, bytes: &[u8]) -> (Vec<D::Event>, DecodeStats) {
    let mut events = Vec::new();
    d.push_with(bytes, &mut |e| events.push(e));
    d.finish_with(&mut |e| events.push(e));
    (events, *d.stats())
}

/// Inside a decoder's `impl`: `poll`, `finish` and `drain_pending` for a
/// decoder with a `pending: VecDeque<$event>` field and a `finish_with`;
/// with `bytes`, also `push` over `push_with(&[u8], ..)`.
macro_rules! queued_form {
    ($event:ty) => {
        /// The next event in stream order; `None` when everything pushed so
        /// far has been handed out.
        pub fn poll(&mut self) -> Option<$event> {
            self.pending.pop_front()
        }

        /// Ends the stream (see [`finish_with`](Self::finish_with)); the last
        /// events wait for [`poll`](Self::poll).
        pub fn finish(&mut self) {
            let mut pending = std::mem::take(&mut self.pending);
            self.finish_with(&mut |e| pending.push_back(e));
            self.pending = pending;
        }

        /// Hands out what `push` queued, before a callback form runs.
        #[inline]
        fn drain_pending(&mut self, out: &mut impl FnMut($event)) {
            while let Some(e) = self.pending.pop_front() {
                out(e);
            }
        }
    };
    ($event:ty, bytes) => {
        $crate::queued::queued_form!($event);

        /// Feeds the next bytes. The events they complete wait, in stream
        /// order, for [`poll`](Self::poll). Gives exactly the events of
        /// [`push_with`](Self::push_with).
        pub fn push(&mut self, bytes: &[u8]) {
            let mut pending = std::mem::take(&mut self.pending);
            self.push_with(bytes, &mut |e| pending.push_back(e));
            self.pending = pending;
        }
    };
}

pub(crate) use queued_form;

/// `impl ByteDecoder` by the decoder's own methods.
macro_rules! byte_decoder {
    ($decoder:ty, $event:ty) => {
        impl $crate::queued::ByteDecoder for $decoder {
            type Event = $event;
            fn push(&mut self, bytes: &[u8]) {
                <$decoder>::push(self, bytes)
            }
            fn poll(&mut self) -> Option<$event> {
                <$decoder>::poll(self)
            }
            fn finish(&mut self) {
                <$decoder>::finish(self)
            }
            fn push_with(&mut self, bytes: &[u8], out: &mut impl FnMut($event)) {
                <$decoder>::push_with(self, bytes, out)
            }
            fn finish_with(&mut self, out: &mut impl FnMut($event)) {
                <$decoder>::finish_with(self, out)
            }
            fn stats(&self) -> &$crate::stats::DecodeStats {
                <$decoder>::stats(self)
            }
        }
    };
}

pub(crate) use byte_decoder;
