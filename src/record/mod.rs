//! Recording runs as rosbag2 MCAP files, and reading them back.
//!
//! Why knr writes its own bags: users without a ROS install still get a file that
//! `ros2 bag info/play`, Foxglove and PlotJuggler open, and `knr identify` / `knr plot` work from
//! the same file. The file follows the MCAP `ros2` profile exactly as rosbag2's MCAP storage
//! writes it: profile `ros2`, one channel per topic with message encoding `cdr` (with the CDR
//! encapsulation header), `ros2msg` schemas holding the full definition text with every
//! dependency ([`schema`]), and `offered_qos_profiles` channel metadata.
//!
//! - [`writer`]: the [`Recorder`], a bounded queue to a writer thread; the control loop never
//!   blocks on the disk.
//! - [`reader`]: [`Bag`], which also recovers the complete chunks of a file whose writer was
//!   killed.
//! - [`identify`]: fits a Koopman model from the `state` and `command` channels of a bag.
//! - [`figure`]: the tracking figure of a recorded run.
//! - [`scenario`]: the series a run whose plant changes is scored on.

#[cfg(feature = "plot")]
pub mod figure;
pub mod identify;
pub mod reader;
pub mod scenario;
pub mod schema;
pub mod writer;

pub use reader::{Bag, BagChannel, BagMessage};
pub use schema::MsgType;
pub use writer::{ChannelId, ChannelSpec, QosDesc, RecordStats, Recorder, RecorderOptions};

/// Errors of recording and reading bags; each names the file.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// Reading or writing the file failed.
    #[error("{0}: {1}")]
    Io(String, String),
    /// The MCAP layer refused.
    #[error("{0}: MCAP: {1}")]
    Mcap(String, String),
    /// The bag lacks what was asked for, or has it twice.
    #[error("{0}: {1}")]
    Content(String, String),
    /// A message did not decode as its channel's type.
    #[error("{0}: topic {1}: message {2} does not decode: {3}")]
    Decode(String, String, u32, String),
}

fn set_background_priority() {
    crate::rt::set_idle();
}

/// Back to the normal policy: the writer finishing a file after the loop stopped.
fn set_normal_priority() {
    crate::rt::set_normal();
}
