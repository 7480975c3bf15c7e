//! Batched copies of the executor's control-rate publications, for recorders.
//!
//! A key marked `"batched": true` in the registry (the executor's: `ltodo/executor/setpoint`)
//! carries one small message per control period. Over Zenoh every message costs a send, a route
//! and a receive however small it is, so a recorder subscribing to the setpoint stream itself
//! would cost the stack more than the recording is worth. The executor therefore also collects
//! each such publication, while anybody subscribes to `ltodo/stream/executor/<instance>`, and
//! publishes them as one `MessageBatch` every [`PERIOD`] (sooner at [`MAX_MESSAGES`] or
//! [`MAX_BYTES`]), with each payload and its publication time. The Python services do the same
//! (`services/runtime/streams.py`); the recorder writes the messages back on their own keys.
//!
//! The batcher lives on the publisher thread (never the setpoint loop's), so it takes no lock.
//! Whether anybody listens is asked once per period, not per message; batches are numbered (the
//! header's `seq`) and published with congestion control `Drop`, so a slow recorder loses whole
//! batches (it counts them from the gaps) and never delays a setpoint.

use std::time::{Duration, Instant};

use prost::Message;

use crate::msgs;

/// Time between batches: a recording lags the bus by at most this.
pub const PERIOD: Duration = Duration::from_millis(50);
/// Messages in one batch at most.
pub const MAX_MESSAGES: usize = 512;
/// Payload bytes in one batch at most (a batch is sent as soon as it reaches this).
pub const MAX_BYTES: usize = 256 * 1024;

/// Where batches go.
pub trait BatchSink {
    /// Whether anybody subscribes to the stream key.
    fn listening(&self) -> bool;
    /// Publishes one encoded `MessageBatch`.
    fn send(&self, batch: Vec<u8>);
}

/// Collects publications of batched keys and sends them as `MessageBatch`es to its sink.
pub struct StreamBatcher<S: BatchSink> {
    sink: S,
    service: String,
    instance: String,
    period: Duration,
    seq: u64,
    pending: Vec<msgs::BatchedMessage>,
    pending_bytes: usize,
    last_flush: Instant,
    active: bool,
    /// Batches sent.
    pub published: u64,
    /// Messages sent in them.
    pub batched: u64,
}

impl<S: BatchSink> StreamBatcher<S> {
    /// A batcher for the process `service`/`instance`, sending every `period`.
    pub fn new(sink: S, service: &str, instance: &str, period: Duration, now: Instant) -> Self {
        let active = sink.listening();
        Self {
            sink,
            service: service.to_string(),
            instance: instance.to_string(),
            period,
            seq: 0,
            pending: Vec::new(),
            pending_bytes: 0,
            last_flush: now,
            active,
            published: 0,
            batched: 0,
        }
    }

    /// Keeps one publication of `key` (published at `published_ns`) for the next batch; nothing
    /// while nobody listens.
    pub fn offer(&mut self, key: &str, payload: &[u8], published_ns: u64) {
        if !self.active {
            return;
        }
        self.pending.push(msgs::BatchedMessage {
            key: key.to_string(),
            payload: payload.to_vec(),
            published_ns,
        });
        self.pending_bytes += payload.len();
        if self.pending.len() >= MAX_MESSAGES || self.pending_bytes >= MAX_BYTES {
            self.flush();
        }
    }

    /// Sends the batch when its period is over, and asks again whether anybody listens.
    pub fn tick(&mut self, now: Instant) {
        if now.duration_since(self.last_flush) >= self.period {
            self.flush();
            self.last_flush = now;
            self.active = self.sink.listening();
        }
    }

    /// Sends what is waiting now.
    pub fn flush(&mut self) {
        if self.pending.is_empty() {
            return;
        }
        let messages = std::mem::take(&mut self.pending);
        self.pending_bytes = 0;
        let n = messages.len() as u64;
        let batch = msgs::MessageBatch {
            header: Some(msgs::Header {
                stamp_ns: crate::node::now_ns(),
                seq: self.seq,
                frame_id: String::new(),
                trace_id: String::new(),
            }),
            service: self.service.clone(),
            instance: self.instance.clone(),
            messages,
            dropped: 0,
        };
        self.seq += 1;
        self.sink.send(batch.encode_to_vec());
        self.published += 1;
        self.batched += n;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::cell::{Cell, RefCell};

    #[derive(Default)]
    struct Sink {
        listening: Cell<bool>,
        sent: RefCell<Vec<msgs::MessageBatch>>,
    }

    impl BatchSink for &Sink {
        fn listening(&self) -> bool {
            self.listening.get()
        }
        fn send(&self, batch: Vec<u8>) {
            self.sent
                .borrow_mut()
                .push(msgs::MessageBatch::decode(batch.as_slice()).unwrap());
        }
    }

    #[test]
    fn batches_go_out_per_period_in_order_numbered_with_their_times() {
        let sink = Sink::default();
        sink.listening.set(true);
        let t0 = Instant::now();
        let mut b = StreamBatcher::new(&sink, "executor", "ex-1", PERIOD, t0);
        for i in 0..10u8 {
            b.offer("ltodo/executor/setpoint", &[i], 100 + u64::from(i));
            b.tick(t0 + Duration::from_millis(u64::from(i) * 10));
        }
        b.flush();
        let sent = sink.sent.borrow();
        // ticks at 0..90 ms: the period ends at 50 ms (messages 0-5), the rest at the flush
        assert_eq!(sent.len(), 2);
        assert_eq!(sent[0].messages.len(), 6);
        let seqs: Vec<u64> = sent
            .iter()
            .map(|s| s.header.as_ref().unwrap().seq)
            .collect();
        assert_eq!(seqs, vec![0, 1]);
        let all: Vec<(u8, u64)> = sent
            .iter()
            .flat_map(|s| s.messages.iter().map(|m| (m.payload[0], m.published_ns)))
            .collect();
        assert_eq!(
            all,
            (0..10u8)
                .map(|i| (i, 100 + u64::from(i)))
                .collect::<Vec<_>>()
        );
        assert!(sent
            .iter()
            .all(|s| s.service == "executor" && s.instance == "ex-1"));
        assert_eq!((b.published, b.batched), (2, 10));
    }

    #[test]
    fn a_full_batch_goes_out_at_once_and_nothing_is_kept_while_nobody_listens() {
        let sink = Sink::default();
        let t0 = Instant::now();
        let mut b = StreamBatcher::new(&sink, "executor", "e", PERIOD, t0);
        b.offer("ltodo/executor/setpoint", &[1], 1);
        b.tick(t0 + PERIOD); // nobody listened: nothing kept, nothing sent; a subscriber comes
        assert!(sink.sent.borrow().is_empty());
        sink.listening.set(true);
        b.tick(t0 + 2 * PERIOD);
        for _ in 0..MAX_MESSAGES {
            b.offer("ltodo/executor/setpoint", &[2], 2);
        }
        let sent = sink.sent.borrow();
        assert_eq!(sent.len(), 1, "a full batch does not wait for its period");
        assert_eq!(sent[0].messages.len(), MAX_MESSAGES);
    }
}
