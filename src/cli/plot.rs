//! `knr plot`: the figure of a recording (drawn by [`knr::record::figure`]).

use anyhow::Result;
use clap::Args;
use std::path::PathBuf;

#[derive(Args)]
pub struct PlotArgs {
    /// The recording (.mcap; the files of a split recording, in any order).
    #[arg(required = true, num_args = 1..)]
    bag: Vec<PathBuf>,
    /// The PNG to write.
    #[arg(short = 'o', long = "output")]
    output: PathBuf,
    /// Figure title (default: the file name).
    #[arg(long)]
    title: Option<String>,
    /// Also mark the parameter changes recorded in this bag (a `knr plant --record` file of
    /// the same run, e.g. `knr demo`'s plant.mcap; same host, same clock).
    #[arg(long, value_name = "PLANT.mcap")]
    changes_from: Option<PathBuf>,
}

pub fn run(a: PlotArgs) -> Result<()> {
    let b = knr::record::Bag::open_many(&a.bag)?;
    if let Some(why) = &b.recovered {
        eprintln!(
            "{}: incomplete file ({why}); plotting its complete chunks",
            b.path
        );
    }
    let title = a.title.unwrap_or_else(|| {
        let name = a.bag[0]
            .file_name()
            .map(|f| f.to_string_lossy().into_owned())
            .unwrap_or_default();
        format!("knr: {name}")
    });
    let extra = match &a.changes_from {
        Some(p) => vec![knr::record::figure::ExtraMarks {
            label: "plant change".into(),
            log_times_ns: knr::record::figure::change_times(&knr::record::Bag::open(p)?),
        }],
        None => Vec::new(),
    };
    let r = knr::record::figure::figure_with(&b, &a.output, &title, &extra)?;
    println!(
        "wrote {} ({} status samples, {} state samples, {} true states, {} models, {} detections, {:.1} s)",
        a.output.display(),
        r.status_samples,
        r.state_samples,
        r.true_samples,
        r.models,
        r.detections,
        r.duration_s
    );
    Ok(())
}
