//! `knr identify`: fit the Koopman model offline from a recording, with the run's config, and
//! write it where `knr controller --model` reads it.

use super::write_file;
use anyhow::Result;
use clap::{Args, ValueEnum};
use knr::config::Config;
use knr::record::identify::{identify, DataChoice, IdentifyOptions};
use std::path::PathBuf;

#[derive(Args)]
pub struct IdentifyArgs {
    /// The recording (.mcap; the files of a split recording, in any order).
    #[arg(required = true, num_args = 1..)]
    bag: Vec<PathBuf>,
    /// ROS 2 params file: basis, step, ridge, window (the run's config).
    #[arg(long)]
    config: PathBuf,
    /// Write the model (YAML) here.
    #[arg(short = 'o', long = "output")]
    output: PathBuf,
    /// Data: `last` = what the controller's last accepted model was fit on (default when
    /// the bag has knr's status and model channels), `all` = every usable sample.
    #[arg(long, value_enum)]
    data: Option<DataArg>,
    /// State topic (default: the one Float64MultiArray channel named .../state).
    #[arg(long)]
    state_topic: Option<String>,
    /// Command topic (default: .../command).
    #[arg(long)]
    command_topic: Option<String>,
    /// Write the report (JSON) here too.
    #[arg(long)]
    json: Option<PathBuf>,
}

/// `--data`, as clap spells it.
#[derive(Clone, Copy, Debug, ValueEnum)]
enum DataArg {
    Last,
    All,
}

impl From<DataArg> for DataChoice {
    fn from(d: DataArg) -> Self {
        match d {
            DataArg::Last => DataChoice::Last,
            DataArg::All => DataChoice::All,
        }
    }
}

pub fn run(a: IdentifyArgs) -> Result<()> {
    let cfg = Config::load(&a.config)?;
    let b = knr::record::Bag::open_many(&a.bag)?;
    if let Some(why) = &b.recovered {
        eprintln!(
            "{}: incomplete file ({why}); using the {} messages of its complete chunks",
            b.path,
            b.messages.len()
        );
    }
    let opts = IdentifyOptions {
        state_topic: a.state_topic,
        command_topic: a.command_topic,
        data: a.data.map(DataChoice::from),
    };
    let (model, report) = identify(&b, &cfg, &opts)?;
    write_file(&a.output, &model.to_yaml()?)?;
    let text = serde_json::to_string_pretty(&report)? + "\n";
    print!("{text}");
    if let Some(p) = &a.json {
        write_file(p, &text)?;
    }
    eprintln!(
        "wrote {} ({} basis functions, {} pairs, condition number {:.3e})",
        a.output.display(),
        model.dim(),
        report.pairs,
        report.condition_number
    );
    Ok(())
}
