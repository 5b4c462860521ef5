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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::record::{MsgType, QosDesc};
    use crate::wire::Float64MultiArray;
    use tungstenite::client::IntoClientRequest;
    use tungstenite::Message;

    type Client = tungstenite::WebSocket<tungstenite::stream::MaybeTlsStream<std::net::TcpStream>>;

    /// A raw ws-protocol client: connect offering `foxglove.sdk.v1`, read the advertisement,
    /// subscribe to every channel; the channel topics.
    fn connect_and_subscribe(addr: SocketAddr) -> (Client, Vec<String>) {
        let mut req = format!("ws://{addr}").into_client_request().unwrap();
        req.headers_mut()
            .insert("sec-websocket-protocol", "foxglove.sdk.v1".parse().unwrap());
        let (mut ws, _) = tungstenite::connect(req).unwrap();
        loop {
            let Message::Text(t) = ws.read().unwrap() else {
                continue;
            };
            let v: serde_json::Value = serde_json::from_str(&t).unwrap();
            if v["op"] != "advertise" {
                continue;
            }
            let channels = v["channels"].as_array().unwrap();
            let subs: Vec<_> = channels
                .iter()
                .enumerate()
                .map(|(i, c)| serde_json::json!({"id": i, "channelId": c["id"]}))
                .collect();
            let sub = serde_json::json!({"op": "subscribe", "subscriptions": subs});
            ws.send(Message::Text(sub.to_string().into())).unwrap();
            let topics = channels
                .iter()
                .map(|c| c["topic"].as_str().unwrap().to_string())
                .collect();
            return (ws, topics);
        }
    }

    /// Wait until a viewer subscribes to channel 0 (the server takes subscriptions on its
    /// own thread).
    fn subscribed(live: &LiveView) {
        for _ in 0..500 {
            if live.channels[0].has_sinks() {
                return;
            }
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        panic!("no subscription reached the channel");
    }

    /// A viewer that subscribes and then stops reading cannot hold up the node: far more data
    /// than any socket buffer holds is logged without waiting (the SDK drops the stalled
    /// client's oldest messages), and a second viewer is still served and decodes the data.
    #[test]
    fn a_stalled_viewer_never_blocks_the_node() {
        let channels = vec![ChannelSpec {
            topic: "/knr/state".into(),
            msg: MsgType::Float64MultiArray,
            qos: QosDesc {
                reliable: true,
                transient_local: false,
                depth: 10,
            },
        }];
        let mut live = LiveView::start("127.0.0.1:0".parse().unwrap(), "test", &channels).unwrap();
        assert!(live.url().starts_with("ws://127.0.0.1:") && live.addr().port() != 0);
        let (stalled, topics) = connect_and_subscribe(live.addr());
        assert_eq!(topics, ["/knr/state"]);
        subscribed(&live);
        // 8 KiB messages until 400 MiB went out, with the stalled viewer never reading
        let msg = Float64MultiArray {
            layout: Default::default(),
            data: vec![0.5; 1024],
        };
        let (done, finished) = std::sync::mpsc::channel();
        let logger = std::thread::spawn(move || {
            for i in 0..50_000u64 {
                live.log(ChannelId(0), i, &msg);
            }
            let _ = done.send(());
            (live, msg)
        });
        // a generous bound on a loop that takes well under a second: a blocked log never ends
        finished
            .recv_timeout(std::time::Duration::from_secs(60))
            .expect("logging to a stalled viewer blocked");
        let (mut live, msg) = logger.join().unwrap();

        // a fresh viewer gets the messages logged from now on, CDR as the schema says
        let (mut fresh, _) = connect_and_subscribe(live.addr());
        if let tungstenite::stream::MaybeTlsStream::Plain(tcp) = fresh.get_mut() {
            tcp.set_read_timeout(Some(std::time::Duration::from_millis(20)))
                .unwrap();
        }
        // log until a message reaches it (its subscription is taken asynchronously)
        let got = (0..500)
            .find_map(|_| {
                live.log(ChannelId(0), 1, &msg);
                match fresh.read() {
                    Ok(Message::Binary(b)) => Some(b),
                    _ => None,
                }
            })
            .expect("the fresh viewer got no message");
        // opcode 1 (message data), subscription id u32, log time u64, then the CDR message
        assert_eq!(got[0], 1);
        let cdr = &got[13..];
        assert_eq!(cdr[..4], CDR_LE_HEADER);
        let back: Float64MultiArray =
            cdr_encoding::from_bytes::<_, byteorder::LittleEndian>(&cdr[4..])
                .unwrap()
                .0;
        assert_eq!(back, msg);
        drop(stalled);
    }
}
