//! `knr plot`: the tracking figure of a recorded run.
//!
//! From knr's `status` channel: outputs y = h(x) against the reference r(t) (top), commands
//! (bottom), explore and safe phases shaded, and a dashed grey line at every model the
//! controller accepted (the `model` channel). A bag without `status` (e.g. `knr plant
//! --record`) gives states and inputs from the `state` and `command` channels instead. Names
//! and units come from the bag's `knr` metadata record when it has one.

use super::{Bag, RecordError};
use crate::plot::{Panel, PlotError, Series, Shade};
use crate::wire::{ControllerStatus, Float64MultiArray};
use std::path::Path;

/// What the figure shows.
#[derive(Clone, Debug, serde::Serialize)]
pub struct FigureReport {
    /// Status samples (0 for a plant-side bag).
    pub status_samples: usize,
    /// State samples drawn when there is no status channel.
    pub state_samples: usize,
    /// Accepted models marked.
    pub models: usize,
    /// Seconds covered.
    pub duration_s: f64,
}

/// Errors of [`figure`].
#[derive(Debug, thiserror::Error)]
pub enum FigureError {
    /// The bag.
    #[error(transparent)]
    Bag(#[from] RecordError),
    /// Drawing.
    #[error(transparent)]
    Plot(#[from] PlotError),
    /// Nothing to draw.
    #[error("{0}: no status, state or command messages to plot")]
    Empty(String),
}

fn meta_list(bag: &Bag, key: &str) -> Vec<String> {
    bag.metadata
        .get("knr")
        .and_then(|m| m.get(key))
        .and_then(|v| serde_json::from_str::<Vec<String>>(v).ok())
        .unwrap_or_default()
}

fn with_unit(name: &str, unit: &str) -> String {
    if unit.is_empty() {
        name.to_string()
    } else {
        format!("{name} [{unit}]")
    }
}

/// Names with units: `names[i]` with `units[i]` (missing names become `default1`, ...).
fn labels(names: &[String], units: &[String], dim: usize, default: &str) -> Vec<String> {
    (0..dim)
        .map(|i| {
            let name = names
                .get(i)
                .cloned()
                .unwrap_or_else(|| format!("{default}{}", i + 1));
            with_unit(&name, units.get(i).map(String::as_str).unwrap_or(""))
        })
        .collect()
}

/// Names and units of the run, from the bag's `knr` metadata record (empty when it has none).
struct Names {
    states: Vec<String>,
    inputs: Vec<String>,
    outputs: Vec<String>,
    state_units: Vec<String>,
    input_units: Vec<String>,
    /// An output that is a state has the state's unit.
    output_units: Vec<String>,
}

impl Names {
    fn of(bag: &Bag) -> Self {
        let states = meta_list(bag, "states");
        let outputs = meta_list(bag, "outputs");
        let state_units = meta_list(bag, "state_units");
        let output_units = outputs
            .iter()
            .map(|o| {
                states
                    .iter()
                    .position(|s| s == o)
                    .and_then(|i| state_units.get(i).cloned())
                    .unwrap_or_default()
            })
            .collect();
        Self {
            inputs: meta_list(bag, "inputs"),
            input_units: meta_list(bag, "input_units"),
            states,
            outputs,
            state_units,
            output_units,
        }
    }
}

/// An axis label: the names joined, or `fallback`.
fn axis(ls: &[String], fallback: &str) -> String {
    if ls.is_empty() {
        fallback.to_string()
    } else {
        ls.join(", ")
    }
}

/// Seconds since the bag's first message.
struct Clock(u64);

impl Clock {
    fn of(bag: &Bag) -> Self {
        Self(bag.messages.iter().map(|m| m.log_time).min().unwrap_or(0))
    }
    fn secs(&self, ns: u64) -> f64 {
        (ns as i128 - self.0 as i128) as f64 * 1e-9
    }
}

/// Draw the figure of `bag` into `path` (PNG).
pub fn figure(bag: &Bag, path: &Path, title: &str) -> Result<FigureReport, FigureError> {
    let clock = Clock::of(bag);
    let names = Names::of(bag);
    let model_times: Vec<f64> = bag
        .find("knr_msgs/msg/KoopmanModel", "model")
        .ok()
        .map(|ch| bag.on(ch).iter().map(|m| clock.secs(m.log_time)).collect())
        .unwrap_or_default();
    let marks = Marks {
        path,
        title,
        model_times: &model_times,
    };
    if let Ok(ch) = bag.find("knr_msgs/msg/ControllerStatus", "status") {
        let mut t = Vec::new();
        let mut rows: Vec<ControllerStatus> = Vec::new();
        for m in bag.on(ch) {
            if let Ok(s) = bag.decode::<ControllerStatus>(m) {
                t.push(clock.secs(m.log_time));
                rows.push(s);
            }
        }
        if !rows.is_empty() {
            return status_figure(&marks, &names, &t, &rows);
        }
    }
    plant_figure(bag, &clock, &marks, &names)
}

/// Where the figure goes and the model lines it carries.
struct Marks<'a> {
    path: &'a Path,
    title: &'a str,
    model_times: &'a [f64],
}

impl Marks<'_> {
    fn draw(&self, panels: &[Panel], shades: &[Shade]) -> Result<(), PlotError> {
        let (path, title) = (self.path, self.title);
        crate::plot::panels_figure_marked(
            path,
            title,
            panels,
            shades,
            self.model_times,
            "model accepted",
        )
    }
}

/// The explore and safe phases of the status rows as shaded spans; each reaches the start of
/// the next phase, so adjacent phases touch.
fn phase_shades(t: &[f64], rows: &[ControllerStatus]) -> Vec<Shade> {
    let mut shades = Vec::new();
    let mut i = 0;
    while i < rows.len() {
        let p = rows[i].phase;
        let mut j = i;
        while j + 1 < rows.len() && rows[j + 1].phase == p {
            j += 1;
        }
        let label = match p {
            0 => Some("explore"),
            2 => Some("safe (stale state)"),
            _ => None,
        };
        if let Some(l) = label {
            let end = t.get(j + 1).copied().unwrap_or(t[j]);
            shades.push(Shade {
                t0: t[i],
                t1: end,
                label: l.into(),
            });
        }
        i = j + 1;
    }
    shades
}

/// A controller's bag: outputs against the reference, and the commands, from `status`.
fn status_figure(
    marks: &Marks,
    names: &Names,
    t: &[f64],
    rows: &[ControllerStatus],
) -> Result<FigureReport, FigureError> {
    let k = rows.iter().map(|r| r.output.len()).max().unwrap_or(0);
    let mm = rows.iter().map(|r| r.command.len()).max().unwrap_or(0);
    let y_names = labels(&names.outputs, &names.output_units, k, "y");
    let u_names = labels(&names.inputs, &names.input_units, mm, "u");
    let col = |f: &dyn Fn(&ControllerStatus) -> &Vec<f64>, i: usize| -> Vec<f64> {
        rows.iter()
            .map(|r| f(r).get(i).copied().unwrap_or(f64::NAN))
            .collect()
    };
    let mut out_series = Vec::new();
    for (i, name) in y_names.iter().enumerate() {
        out_series.push(Series {
            label: format!("y: {name}"),
            t,
            v: col(&|r| &r.output, i),
            dashed: false,
        });
        out_series.push(Series {
            label: format!("r: {name}"),
            t,
            v: col(&|r| &r.setpoint, i),
            dashed: true,
        });
    }
    let in_series: Vec<Series> = u_names
        .iter()
        .enumerate()
        .map(|(j, name)| Series {
            label: name.clone(),
            t,
            v: col(&|r| &r.command, j),
            dashed: false,
        })
        .collect();
    let y_axis = format!("output / reference: {}", axis(&y_names, "y"));
    let u_axis = format!("command: {}", axis(&u_names, "u"));
    let panels = [
        Panel {
            y_label: &y_axis,
            series: out_series,
        },
        Panel {
            y_label: &u_axis,
            series: in_series,
        },
    ];
    marks.draw(&panels, &phase_shades(t, rows))?;
    Ok(FigureReport {
        status_samples: rows.len(),
        state_samples: 0,
        models: marks.model_times.len(),
        duration_s: t.last().copied().unwrap_or(0.0) - t[0],
    })
}

/// The times and values of a `Float64MultiArray` channel named `.../suffix` (none: empty).
fn arrays(bag: &Bag, clock: &Clock, suffix: &str) -> (Vec<f64>, Vec<Vec<f64>>) {
    let mut t = Vec::new();
    let mut v = Vec::new();
    if let Ok(ch) = bag.find("std_msgs/msg/Float64MultiArray", suffix) {
        for m in bag.on(ch) {
            if let Ok(a) = bag.decode::<Float64MultiArray>(m) {
                t.push(clock.secs(m.log_time));
                v.push(a.data);
            }
        }
    }
    (t, v)
}

/// One series per component of `rows` (NaN where a row is short).
fn component_series<'a>(names: &[String], t: &'a [f64], rows: &[Vec<f64>]) -> Vec<Series<'a>> {
    names
        .iter()
        .enumerate()
        .map(|(i, name)| Series {
            label: name.clone(),
            t,
            v: rows
                .iter()
                .map(|r| r.get(i).copied().unwrap_or(f64::NAN))
                .collect(),
            dashed: false,
        })
        .collect()
}

/// A plant-side (or foreign) bag: states and commands.
fn plant_figure(
    bag: &Bag,
    clock: &Clock,
    marks: &Marks,
    names: &Names,
) -> Result<FigureReport, FigureError> {
    let (ts, xs) = arrays(bag, clock, "state");
    let (tu, us) = arrays(bag, clock, "command");
    if ts.is_empty() && tu.is_empty() {
        return Err(FigureError::Empty(bag.path.clone()));
    }
    let n = xs.iter().map(Vec::len).max().unwrap_or(0);
    let mm = us.iter().map(Vec::len).max().unwrap_or(0);
    let x_names = labels(&names.states, &names.state_units, n, "x");
    let u_names = labels(&names.inputs, &names.input_units, mm, "u");
    let x_axis = format!("state: {}", axis(&x_names, "x"));
    let u_axis = format!("command: {}", axis(&u_names, "u"));
    let panels = [
        Panel {
            y_label: &x_axis,
            series: component_series(&x_names, &ts, &xs),
        },
        Panel {
            y_label: &u_axis,
            series: component_series(&u_names, &tu, &us),
        },
    ];
    marks.draw(&panels, &[])?;
    let end = ts.last().or(tu.last()).copied().unwrap_or(0.0);
    Ok(FigureReport {
        status_samples: 0,
        state_samples: xs.len(),
        models: marks.model_times.len(),
        duration_s: end,
    })
}
