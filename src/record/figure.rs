//! `knr plot`: the tracking figure of a recorded run.
//!
//! From knr's `status` channel: outputs y = h(x) against the reference r(t) (top), with the
//! true output h(x_true) when the bag has the plant's `true_state`, and the commands (bottom);
//! explore and safe phases shaded; dashed lines at every model swap (grey, increments of
//! `status.model_version`), every detected change (red, increments of
//! `status.changes_detected`) and any further marks the caller gives (e.g. the plant's
//! scheduled changes, [`change_times`]). A bag without `status` (e.g. `knr plant --record`)
//! gives states (and true states) and inputs from the `state` and `command` channels instead,
//! with its own parameter changes marked. Names and units come from the bag's `knr` metadata
//! record when it has one.

use super::{Bag, RecordError};
use crate::plot::MarkSet;
use crate::plot::{Panel, PlotError, Series, Shade};
use crate::wire::{ControllerStatus, Float64MultiArray, ParameterEvent};
use std::path::Path;

/// What the figure shows.
#[derive(Clone, Debug, serde::Serialize)]
pub struct FigureReport {
    /// Status samples (0 for a plant-side bag).
    pub status_samples: usize,
    /// State samples drawn when there is no status channel.
    pub state_samples: usize,
    /// Model swaps (accepted models) marked.
    pub models: usize,
    /// Detected changes marked.
    pub detections: usize,
    /// True-state samples drawn.
    pub true_samples: usize,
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

/// Vertical marks the caller adds to a bag's figure, at log times of the bag's clock (ns).
#[derive(Clone, Debug)]
pub struct ExtraMarks {
    /// Legend label.
    pub label: String,
    /// Log times (ns; the same clock as the bag's log times, e.g. the system clock of a
    /// recording on the same host).
    pub log_times_ns: Vec<u64>,
}

/// Log times (ns) of the parameter changes in `bag` (`/parameter_events` with changed
/// parameters: the plant's runtime sets and `--change`s); empty without that channel.
pub fn change_times(bag: &Bag) -> Vec<u64> {
    let Ok(ch) = bag.find("rcl_interfaces/msg/ParameterEvent", "parameter_events") else {
        return Vec::new();
    };
    bag.on(ch)
        .iter()
        .filter(|m| {
            bag.decode::<ParameterEvent>(m)
                .is_ok_and(|e| !e.changed_parameters.is_empty())
        })
        .map(|m| m.log_time)
        .collect()
}

/// Draw the figure of `bag` into `path` (PNG).
pub fn figure(bag: &Bag, path: &Path, title: &str) -> Result<FigureReport, FigureError> {
    figure_with(bag, path, title, &[])
}

/// [`figure`] with further marks.
pub fn figure_with(
    bag: &Bag,
    path: &Path,
    title: &str,
    extra: &[ExtraMarks],
) -> Result<FigureReport, FigureError> {
    let clock = Clock::of(bag);
    let names = Names::of(bag);
    let mut marks = Marks {
        path,
        title,
        sets: Vec::new(),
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
            marks.push("model swap", increments(&t, &rows, |r| r.model_version));
            marks.push(
                "change detected",
                increments(&t, &rows, |r| r.changes_detected),
            );
            marks.extend(extra, &clock);
            return status_figure(bag, &clock, &marks, &names, &t, &rows);
        }
    }
    let model_times: Vec<f64> = bag
        .find("knr_msgs/msg/KoopmanModel", "model")
        .ok()
        .map(|ch| bag.on(ch).iter().map(|m| clock.secs(m.log_time)).collect())
        .unwrap_or_default();
    marks.push("model accepted", model_times);
    let changes = change_times(bag).iter().map(|&ns| clock.secs(ns)).collect();
    marks.push("parameter change", changes);
    marks.extend(extra, &clock);
    plant_figure(bag, &clock, &marks, &names)
}

/// The times of the rows where `count` went up.
fn increments(
    t: &[f64],
    rows: &[ControllerStatus],
    count: fn(&ControllerStatus) -> u32,
) -> Vec<f64> {
    rows.windows(2)
        .zip(&t[1..])
        .filter(|(w, _)| count(&w[1]) > count(&w[0]))
        .map(|(_, &t)| t)
        .collect()
}

/// Where the figure goes and the sets of vertical marks it carries.
struct Marks<'a> {
    path: &'a Path,
    title: &'a str,
    /// (legend label, times in s); the first is the model line.
    sets: Vec<(String, Vec<f64>)>,
}

impl Marks<'_> {
    fn push(&mut self, label: &str, times: Vec<f64>) {
        self.sets.push((label.to_string(), times));
    }

    fn extend(&mut self, extra: &[ExtraMarks], clock: &Clock) {
        for e in extra {
            let times = e.log_times_ns.iter().map(|&ns| clock.secs(ns)).collect();
            self.sets.push((e.label.clone(), times));
        }
    }

    /// Marks of the set `i` (0: models).
    fn count(&self, i: usize) -> usize {
        self.sets.get(i).map_or(0, |s| s.1.len())
    }

    fn draw(&self, panels: &[Panel], shades: &[Shade]) -> Result<(), PlotError> {
        let sets: Vec<MarkSet> = self
            .sets
            .iter()
            .map(|(label, times)| MarkSet { label, times })
            .collect();
        crate::plot::panels_figure_mark_sets(self.path, self.title, panels, shades, &sets)
    }
}

/// The outputs h(x) of the `true_state` channel, one row per message, with the outputs and
/// states of the bag's metadata (none without them or without the channel).
fn true_outputs(bag: &Bag, clock: &Clock, names: &Names) -> (Vec<f64>, Vec<Vec<f64>>) {
    let (t, xs) = arrays(bag, clock, "true_state");
    let states: Vec<&str> = names.states.iter().map(String::as_str).collect();
    let srcs: Vec<&str> = names.outputs.iter().map(String::as_str).collect();
    let Ok(h) = crate::expr::Program::compile(&srcs, &states, &[]) else {
        return (Vec::new(), Vec::new());
    };
    if t.is_empty() || srcs.is_empty() {
        return (Vec::new(), Vec::new());
    }
    let ys = xs
        .iter()
        .map(|x| {
            let mut y = vec![f64::NAN; srcs.len()];
            if x.len() == states.len() {
                h.eval(x, &mut y);
            }
            y
        })
        .collect();
    (t, ys)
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
    bag: &Bag,
    clock: &Clock,
    marks: &Marks,
    names: &Names,
    t: &[f64],
    rows: &[ControllerStatus],
) -> Result<FigureReport, FigureError> {
    let (tt, ys_true) = true_outputs(bag, clock, names);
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
        if !ys_true.is_empty() {
            out_series.push(Series {
                label: format!("y true: {name}"),
                t: &tt,
                v: ys_true
                    .iter()
                    .map(|y| y.get(i).copied().unwrap_or(f64::NAN))
                    .collect(),
                dashed: false,
            });
        }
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
        models: marks.count(0),
        detections: marks.count(1),
        true_samples: ys_true.len(),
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
    let (tt, xt) = arrays(bag, clock, "true_state");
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
    let mut x_series = component_series(&x_names, &ts, &xs);
    let true_names: Vec<String> = x_names.iter().map(|n| format!("{n} true")).collect();
    x_series.extend(component_series(&true_names, &tt, &xt));
    let panels = [
        Panel {
            y_label: &x_axis,
            series: x_series,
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
        models: marks.count(0),
        detections: 0,
        true_samples: xt.len(),
        duration_s: end,
    })
}
