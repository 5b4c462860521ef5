//! `tracing` events of knr to `/rosout` (`rcl_interfaces/msg/Log`), so `ros2 topic echo
//! /rosout`, rqt_console and rosbag see our logs. The terminal keeps its own fmt layer.
//!
//! A node registers its ros2-client logging handle with [`register`]; the layer forwards
//! events at or above the process's log level (the same filter as the terminal's). ros2-client
//! echoes each rosout message into `tracing` itself: a thread-local guard stops that echo from
//! coming back.

use ros2_client::log::LogLevel;
use ros2_client::{NodeLoggingHandle, RosoutRaw};
use std::cell::Cell;
use std::sync::{Mutex, OnceLock};
use tracing::field::{Field, Visit};
use tracing::{Event, Level, Subscriber};
use tracing_subscriber::layer::Context;
use tracing_subscriber::Layer;

static HANDLE: OnceLock<Mutex<Option<(NodeLoggingHandle, String)>>> = OnceLock::new();

thread_local! {
    static INSIDE: Cell<bool> = const { Cell::new(false) };
}

/// Send this process's knr log events to `/rosout` through `handle`, under the ROS logger
/// name of the node (`/knr/controller` logs as `knr.controller`). The first node wins.
pub fn register(handle: NodeLoggingHandle, node_fqn: &str) {
    let cell = HANDLE.get_or_init(|| Mutex::new(None));
    if let Ok(mut g) = cell.lock() {
        if g.is_none() {
            let logger = node_fqn.trim_start_matches('/').replace('/', ".");
            *g = Some((handle, logger));
        }
    }
}

/// Whether the event being logged now is ros2-client's echo of a message this process sends
/// to `/rosout` (the terminal printed the original already).
pub fn echoing() -> bool {
    INSIDE.with(|c| c.get())
}

/// The layer to add to the subscriber.
pub struct RosoutLayer;

struct Text(String);

impl Visit for Text {
    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        if field.name() == "message" {
            self.0.insert_str(0, &format!("{value:?}"));
        } else {
            self.0.push_str(&format!(" {}={value:?}", field.name()));
        }
    }
    fn record_str(&mut self, field: &Field, value: &str) {
        if field.name() == "message" {
            self.0.insert_str(0, value);
        } else {
            self.0.push_str(&format!(" {}={value}", field.name()));
        }
    }
}

impl<S: Subscriber> Layer<S> for RosoutLayer {
    fn on_event(&self, event: &Event<'_>, _ctx: Context<'_, S>) {
        if INSIDE.with(|c| c.get()) {
            return;
        }
        let meta = event.metadata();
        if !meta.target().starts_with("knr") {
            return;
        }
        let Some(cell) = HANDLE.get() else { return };
        let Ok(guard) = cell.lock() else { return };
        let Some((handle, logger)) = guard.as_ref() else {
            return;
        };
        let mut text = Text(String::new());
        event.record(&mut text);
        let level = match *meta.level() {
            Level::ERROR => LogLevel::Error,
            Level::WARN => LogLevel::Warn,
            Level::INFO => LogLevel::Info,
            _ => LogLevel::Debug,
        };
        INSIDE.with(|c| c.set(true));
        handle.rosout_raw(
            ros2_client::builtin_interfaces::Time::now(),
            level,
            logger,
            &text.0,
            meta.file().unwrap_or(""),
            meta.module_path().unwrap_or(""),
            meta.line().unwrap_or(0),
        );
        INSIDE.with(|c| c.set(false));
    }
}
