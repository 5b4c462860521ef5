//! The live view (`--foxglove [ADDR:PORT]`): a Foxglove WebSocket server inside the node that
//! carries the messages a recording holds, as they happen, to Foxglove (desktop or web) or any
//! client of Foxglove's ws-protocol.
//!
//! Why in the node: watching a run otherwise needs a ROS install (rqt, PlotJuggler) or
//! foxglove_bridge, which needs one too. Why Foxglove's SDK (`foxglove`, websocket feature
//! only): it is the protocol's own implementation (subprotocol negotiation, advertise,
//! subscribe, a bounded lossy queue per client), kept in step with the app; a second
//! implementation of a moving spec would be ours to chase.
//!
//! Channels are the recording's ([`ChannelSpec`]): the same topics, `cdr` with the `ros2msg`
//! schemas, the same log times, so a live session and the bag of the same run look alike in
//! Foxglove. [`Tap`] sends each message to both, so the two cannot drift apart.
//!
//! Cost in the loop: while no client subscribes to a channel, one atomic load per message.
//! With a subscriber, the message is serialized into one reused buffer and the SDK copies it
//! into each client's queue; a slow client loses its oldest messages (the SDK's
//! `send_data_lossy`), the tick never waits. The server runs on its own thread with a
//! current-thread tokio runtime, apart from the node's event loop.
//!
//! The default address is loopback (`127.0.0.1:8765`, foxglove_bridge's port): anyone who can
//! reach the port sees the run, so exposing it on a network is the user's explicit choice.

use super::RosError;
use crate::record::writer::CDR_LE_HEADER;
use crate::record::{ChannelId, ChannelSpec, Recorder};
use foxglove::{Context, PartialMetadata, RawChannel, Schema};
use serde::Serialize;
use std::net::SocketAddr;
use std::sync::Arc;
use std::thread::JoinHandle;

/// `--foxglove` without an address: loopback, foxglove_bridge's default port.
pub const DEFAULT_ADDR: &str = "127.0.0.1:8765";

/// Messages each client's queue holds before its oldest are dropped: two seconds of the
/// controller's topics at 100 Hz, a quarter second at 1 kHz.
const CLIENT_BACKLOG: usize = 1024;

/// The running server and its channels.
pub struct LiveView {
    channels: Vec<Arc<RawChannel>>,
    /// The serialized message, reused.
    buf: Vec<u8>,
    /// The bound address (the port chosen when 0 was asked for).
    addr: SocketAddr,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<JoinHandle<()>>,
}

impl LiveView {
    /// Start serving `channels` (in [`ChannelId`] order) at `addr` as server `name`.
    pub fn start(addr: SocketAddr, name: &str, channels: &[ChannelSpec]) -> Result<Self, RosError> {
        let ctx = Context::new();
        let channels = channels
            .iter()
            .map(|c| {
                let schema = Schema::new(c.msg.name(), "ros2msg", c.msg.definition().into_bytes());
                ctx.channel_builder(&c.topic)
                    .message_encoding("cdr")
                    .schema(schema)
                    .build_raw()
                    .map_err(|e| RosError::Setup(format!("--foxglove: channel {}: {e}", c.topic)))
            })
            .collect::<Result<Vec<_>, _>>()?;
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let (stop, stop_rx) = tokio::sync::oneshot::channel::<()>();
        let name = name.to_string();
        let thread = std::thread::Builder::new()
            .name("knr-foxglove".into())
            .spawn(move || serve(ctx, addr, name, ready_tx, stop_rx))
            .map_err(|e| RosError::Setup(format!("--foxglove: {e}")))?;
        let bound = ready_rx
            .recv()
            .map_err(|_| RosError::Setup("--foxglove: the server thread ended".into()))
            .and_then(|r| r.map_err(|e| RosError::Setup(format!("--foxglove {addr}: {e}"))));
        let bound = match bound {
            Ok(a) => a,
            Err(e) => {
                let _ = thread.join();
                return Err(e);
            }
        };
        Ok(Self {
            channels,
            buf: Vec::with_capacity(1024),
            addr: bound,
            stop: Some(stop),
            thread: Some(thread),
        })
    }

    /// The address clients connect to.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// `ws://ADDR:PORT`, what Foxglove's "Open connection" takes.
    pub fn url(&self) -> String {
        format!("ws://{}", self.addr)
    }

    /// Send `msg` on `channel` with `log_time` (ns since the epoch), if a client subscribes.
    pub fn log<T: Serialize>(&mut self, channel: ChannelId, log_time: u64, msg: &T) {
        let Some(ch) = self.channels.get(channel.0) else {
            return;
        };
        if !ch.has_sinks() {
            return;
        }
        self.buf.clear();
        self.buf.extend_from_slice(&CDR_LE_HEADER);
        if cdr_encoding::to_writer::<T, byteorder::LittleEndian, _>(&mut self.buf, msg).is_ok() {
            ch.log_with_meta(&self.buf, PartialMetadata::with_log_time(log_time));
        }
    }
}

impl Drop for LiveView {
    fn drop(&mut self) {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The server thread: start, report the bound address, serve until told to stop.
fn serve(
    ctx: Arc<Context>,
    addr: SocketAddr,
    name: String,
    ready: std::sync::mpsc::Sender<Result<SocketAddr, String>>,
    stop: tokio::sync::oneshot::Receiver<()>,
) {
    let rt = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => {
            let _ = ready.send(Err(e.to_string()));
            return;
        }
    };
    rt.block_on(async move {
        let started = ctx
            .websocket_server()
            .name(name)
            .bind(addr.ip().to_string(), addr.port())
            .message_backlog_size(CLIENT_BACKLOG)
            .tokio_runtime(&tokio::runtime::Handle::current())
            .start()
            .await;
        let handle = match started {
            Ok(h) => h,
            Err(e) => {
                let _ = ready.send(Err(e.to_string()));
                return;
            }
        };
        let _ = ready.send(Ok(SocketAddr::new(addr.ip(), handle.port())));
        // the node dropping its sender stops the server too
        let _ = stop.await;
        handle.stop().wait().await;
    });
}

/// Where a node's published and received messages go besides DDS: the `--record` file and the
/// `--foxglove` live view, with one channel list and one log time per message.
#[derive(Default)]
pub struct Tap {
    /// `--record`.
    pub recorder: Option<Recorder>,
    /// `--foxglove`.
    pub live: Option<LiveView>,
}

impl Tap {
    /// Whether anything listens (else a caller need not read the clock).
    pub fn active(&self) -> bool {
        self.recorder.is_some() || self.live.is_some()
    }

    /// Record and show `msg` on `channel`: log time `now`, publish time `publish` (ns since
    /// the epoch; see [`Recorder::record`]).
    pub fn record<T: Serialize>(&mut self, channel: ChannelId, now: u64, publish: u64, msg: &T) {
        if let Some(r) = self.recorder.as_mut() {
            r.record(channel, now, publish, msg);
        }
        if let Some(l) = self.live.as_mut() {
            l.log(channel, now, msg);
        }
    }
}
