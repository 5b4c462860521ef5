//! Data pairing: how timed state samples and the commands between them become EDMD snapshot
//! pairs.
//!
//! The pairs need the input that was applied *between* two state samples. Commands change at
//! tick times, which need not coincide with state arrivals (timer trigger), so the input stored
//! with state `x_k` is the time average of the commands over `[t_k, t_{k+1})` as the plant saw
//! them: a command takes effect one actuation latency after it was sent. With the state trigger
//! that average is, up to the latency, the one command computed from `x_k`.
//!
//! The rules of what makes a pair ([`PairingRules`]) are shared by the online controller
//! ([`DataPairing`], sample by sample) and `knr identify` ([`crate::identify`], from a
//! recording), so a model fitted from a bag sees the data the controller saw.

use crate::koopman::Dataset;

/// Where a sample stands relative to the previous one, `h` seconds later.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Gap {
    /// Closer than half a model step: not a sample (faster than the model).
    TooClose,
    /// Within 0.5 to 1.5 steps: the pair continues the segment.
    Continues,
    /// More than 1.5 steps: a hole; a new segment starts.
    Breaks,
}

/// The pairing rules for model step `dt`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PairingRules {
    dt: f64,
}

impl PairingRules {
    /// Rules for a model step of `dt` seconds.
    pub fn new(dt: f64) -> Self {
        Self { dt }
    }

    /// The model step.
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// How a sample `h` seconds after the previous one pairs with it.
    pub fn gap(&self, h: f64) -> Gap {
        if h < 0.5 * self.dt {
            Gap::TooClose
        } else if h > 1.5 * self.dt {
            Gap::Breaks
        } else {
            Gap::Continues
        }
    }

    /// The actuation latency used for pairing, from a measured transport latency: clamped to
    /// `[0, dt/2]` (a larger one would move a command past the next sample), 0 if not finite.
    pub fn actuation_latency(&self, seconds: f64) -> f64 {
        if seconds.is_finite() {
            seconds.clamp(0.0, 0.5 * self.dt)
        } else {
            0.0
        }
    }
}

/// One snapshot pair of the buffer (borrowed).
#[derive(Clone, Copy, Debug)]
pub struct Pair<'a> {
    /// The state.
    pub x: &'a [f64],
    /// The input held from it.
    pub u: &'a [f64],
    /// The next state.
    pub x_next: &'a [f64],
    /// The next state's sample time.
    pub t_next: f64,
    /// The state's sample time.
    pub t: f64,
}

/// Fixed-capacity ring of samples `(t, x, u)`; never grows after construction.
#[derive(Debug)]
pub struct RollingBuffer {
    pub(super) n: usize,
    pub(super) m: usize,
    cap: usize,
    t: Vec<f64>,
    x: Vec<f64>,
    u: Vec<f64>,
    seg: Vec<bool>,
    head: usize,
    len: usize,
    /// Samples pushed since construction (the recursive learner's cursor).
    pushes: u64,
}

impl Clone for RollingBuffer {
    fn clone(&self) -> Self {
        let mut b = RollingBuffer::new(self.n, self.m, 2);
        b.clone_from(self);
        b
    }
    /// Reuses this buffer's allocations: a snapshot is a few `memcpy`s.
    fn clone_from(&mut self, o: &Self) {
        self.n = o.n;
        self.m = o.m;
        self.cap = o.cap;
        self.t.clone_from(&o.t);
        self.x.clone_from(&o.x);
        self.u.clone_from(&o.u);
        self.seg.clone_from(&o.seg);
        self.head = o.head;
        self.len = o.len;
        self.pushes = o.pushes;
    }
}

impl RollingBuffer {
    /// Room for `cap` samples of n states and m inputs.
    pub fn new(n: usize, m: usize, cap: usize) -> Self {
        let cap = cap.max(2);
        Self {
            n,
            m,
            cap,
            t: vec![0.0; cap],
            x: vec![0.0; cap * n],
            u: vec![0.0; cap * m],
            seg: vec![false; cap],
            head: 0,
            len: 0,
            pushes: 0,
        }
    }

    /// Capacity in samples.
    pub fn capacity(&self) -> usize {
        self.cap
    }

    /// Stored samples.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether empty.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Append a sample: state `x` at `t`, input `u` held after it; `segment_start` when the
    /// sample does not continue the previous one. Overwrites the oldest when full.
    pub fn push(&mut self, t: f64, x: &[f64], u: &[f64], segment_start: bool) {
        let i = (self.head + self.len) % self.cap;
        self.t[i] = t;
        self.x[i * self.n..(i + 1) * self.n].copy_from_slice(x);
        self.u[i * self.m..(i + 1) * self.m].copy_from_slice(u);
        self.seg[i] = segment_start;
        self.pushes += 1;
        if self.len < self.cap {
            self.len += 1;
        } else {
            self.head = (self.head + 1) % self.cap;
        }
    }

    /// Drop samples older than `t_min`.
    pub fn trim_before(&mut self, t_min: f64) {
        while self.len > 0 && self.t[self.head] < t_min {
            self.head = (self.head + 1) % self.cap;
            self.len -= 1;
        }
    }

    fn idx(&self, k: usize) -> usize {
        (self.head + k) % self.cap
    }

    /// Time of the newest sample.
    pub fn newest_t(&self) -> Option<f64> {
        (self.len > 0).then(|| self.t[self.idx(self.len - 1)])
    }

    /// Samples pushed since construction (never decreases; trimming does not count).
    pub fn pushes(&self) -> u64 {
        self.pushes
    }

    /// The pair that ends `back` samples before the newest, or `None` when that sample starts
    /// a segment or is the oldest stored.
    pub fn recent_pair(&self, back: usize) -> Option<Pair<'_>> {
        let (n, m) = (self.n, self.m);
        let k = self.len.checked_sub(1 + back)?;
        if k == 0 {
            return None;
        }
        let (i, p) = (self.idx(k), self.idx(k - 1));
        if self.seg[i] {
            return None;
        }
        Some(Pair {
            x: &self.x[p * n..(p + 1) * n],
            u: &self.u[p * m..(p + 1) * m],
            x_next: &self.x[i * n..(i + 1) * n],
            t_next: self.t[i],
            t: self.t[p],
        })
    }

    /// Time of the oldest sample.
    pub fn oldest_t(&self) -> Option<f64> {
        (self.len > 0).then(|| self.t[self.idx(0)])
    }

    /// Copy the samples with `t_lo <= t < t_hi` into a data set of pairs (segments are split
    /// at segment starts and at the range ends).
    pub fn dataset(&self, t_lo: f64, t_hi: f64) -> Dataset {
        let (n, m) = (self.n, self.m);
        let mut data = Dataset::new(n, m);
        let mut open = false;
        for k in 0..self.len {
            let i = self.idx(k);
            let t = self.t[i];
            if t < t_lo || t >= t_hi {
                open = false;
                continue;
            }
            let x = &self.x[i * n..(i + 1) * n];
            if !open || self.seg[i] {
                data.begin_segment(x);
                open = true;
            } else {
                let p = self.idx(k - 1);
                data.push(&self.u[p * m..(p + 1) * m], x);
            }
        }
        data
    }

    /// Per-state minimum and maximum over all samples (none when empty): what the buffer holds,
    /// for `/diagnostics` (allocates; not for the tick).
    pub fn state_box(&self) -> Option<(Vec<f64>, Vec<f64>)> {
        if self.len == 0 {
            return None;
        }
        let n = self.n;
        let (mut lo, mut hi) = (vec![f64::INFINITY; n], vec![f64::NEG_INFINITY; n]);
        for k in 0..self.len {
            let i = self.idx(k);
            for j in 0..n {
                let v = self.x[i * n + j];
                lo[j] = lo[j].min(v);
                hi[j] = hi[j].max(v);
            }
        }
        Some((lo, hi))
    }

    /// Per-state standard deviation over all samples (1 where it is 0).
    pub fn state_scale(&self) -> Vec<f64> {
        let n = self.n;
        let mut mean = vec![0.0; n];
        let mut sq = vec![0.0; n];
        for k in 0..self.len {
            let i = self.idx(k);
            for j in 0..n {
                let v = self.x[i * n + j];
                mean[j] += v;
                sq[j] += v * v;
            }
        }
        let c = self.len.max(1) as f64;
        (0..n)
            .map(|j| {
                let mu = mean[j] / c;
                let var = (sq[j] / c - mu * mu).max(0.0);
                if var > 0.0 {
                    var.sqrt()
                } else {
                    1.0
                }
            })
            .collect()
    }
}

/// The sample waiting for its successor (its input average is still open).
#[derive(Clone, Copy, Debug)]
struct Pending {
    t: f64,
    segment_start: bool,
}

/// The time average of the input the plant saw, integrated piecewise between tick times.
#[derive(Debug)]
struct InputAverage {
    /// ∫u dt since the pending sample.
    acc: Vec<f64>,
    /// Seconds integrated.
    span: f64,
    /// Where the integral stands.
    t_last: f64,
    /// The input the plant holds now.
    in_effect: Vec<f64>,
    /// The input it switches to at `t_switch` (one actuation latency after a tick).
    next: Vec<f64>,
    t_switch: Option<f64>,
    /// Scratch: the finished average.
    avg: Vec<f64>,
}

impl InputAverage {
    fn new(m: usize, u0: &[f64]) -> Self {
        Self {
            acc: vec![0.0; m],
            span: 0.0,
            t_last: 0.0,
            in_effect: u0.to_vec(),
            next: vec![0.0; m],
            t_switch: None,
            avg: vec![0.0; m],
        }
    }

    /// Add `h` seconds of the input in effect.
    fn add(&mut self, h: f64) {
        for (a, v) in self.acc.iter_mut().zip(&self.in_effect) {
            *a += v * h;
        }
        self.span += h;
    }

    /// Integrate the input in effect up to `now`, applying a pending switch on the way.
    fn integrate_to(&mut self, now: f64) {
        if let Some(ts) = self.t_switch {
            if ts <= now {
                let h = (ts - self.t_last).max(0.0);
                self.add(h);
                self.t_last = self.t_last.max(ts);
                self.in_effect.copy_from_slice(&self.next);
                self.t_switch = None;
            }
        }
        let h = (now - self.t_last).max(0.0);
        self.add(h);
        self.t_last = self.t_last.max(now);
    }

    /// The average over the time integrated since the pending sample at `t0`, up to `now` (a
    /// tick between the sample and its arrival may have integrated a little past the sample
    /// time, so the span integrated counts, not `now - t0`).
    fn finish(&mut self, t0: f64, now: f64) -> &[f64] {
        let span = if self.span > 0.0 { self.span } else { now - t0 };
        for j in 0..self.avg.len() {
            self.avg[j] = if span > 0.0 {
                self.acc[j] / span
            } else {
                self.in_effect[j]
            };
        }
        &self.avg
    }

    /// Start a new average at `now`.
    fn restart(&mut self, now: f64) {
        self.acc.iter_mut().for_each(|v| *v = 0.0);
        self.span = 0.0;
        self.t_last = now;
    }
}

/// The online data pairing: the rolling buffer of samples and the open input average of the
/// newest one. Nothing here allocates after construction.
#[derive(Debug)]
pub struct DataPairing {
    rules: PairingRules,
    buffer: RollingBuffer,
    pending: Option<Pending>,
    pend_x: Vec<f64>,
    input: InputAverage,
    /// Whether samples are being stored (explore with steps or trials running, track).
    recording: bool,
    /// The next stored sample starts a segment.
    break_segment: bool,
    actuation_latency: f64,
    /// Whether the last `on_state` closed a sample (its input average is in `input.avg`).
    closed: bool,
}

impl DataPairing {
    /// Pairing for `n` states and `m` inputs at step `dt`, room for `cap` samples; the plant
    /// holds `u0` at start.
    pub fn new(n: usize, m: usize, dt: f64, cap: usize, u0: &[f64]) -> Self {
        Self {
            rules: PairingRules::new(dt),
            buffer: RollingBuffer::new(n, m, cap),
            pending: None,
            pend_x: vec![0.0; n],
            input: InputAverage::new(m, u0),
            recording: false,
            break_segment: true,
            actuation_latency: 0.0,
            closed: false,
        }
    }

    /// The stored samples.
    pub fn buffer(&self) -> &RollingBuffer {
        &self.buffer
    }

    /// The stored samples, to trim.
    pub fn buffer_mut(&mut self) -> &mut RollingBuffer {
        &mut self.buffer
    }

    /// Whether samples are being stored.
    pub fn is_recording(&self) -> bool {
        self.recording
    }

    /// The input the plant held between the previous sample and the one the last `on_state`
    /// gave, if that call closed a sample (the state filter's prediction uses it).
    pub fn closed_input(&self) -> Option<&[f64]> {
        self.closed.then_some(&self.input.avg[..])
    }

    /// Set the actuation latency from a measured transport latency ([`PairingRules`]).
    pub fn set_actuation_latency(&mut self, seconds: f64) {
        self.actuation_latency = self.rules.actuation_latency(seconds);
    }

    /// Store samples from the next state on, as a new segment.
    pub fn start(&mut self) {
        self.recording = true;
        self.pending = None;
        self.break_segment = true;
    }

    /// Stop storing, dropping the open sample (a reset is under way: the states until the
    /// next start are not the plant's trajectory).
    pub fn pause(&mut self) {
        self.recording = false;
        self.pending = None;
    }

    /// Stop storing, closing the segment with the open sample: it is the successor of the
    /// previous one; its own input is never used (the next sample starts a segment).
    pub fn stop(&mut self) {
        if let Some(p) = self.pending {
            self.buffer
                .push(p.t, &self.pend_x, &self.input.in_effect, p.segment_start);
        }
        self.recording = false;
        self.pending = None;
        self.break_segment = true;
    }

    /// A state `x` sampled at `now`: closes the open sample's input average and stores it,
    /// and opens `x`. Drops samples older than `window_s` unless `keep_all` (the trials of
    /// the paper's protocol are kept whole for the first fit).
    pub fn on_state(&mut self, now: f64, x: &[f64], window_s: f64, keep_all: bool) {
        self.closed = false;
        if !self.recording {
            self.pending = None;
            return;
        }
        let gap_break = match self.pending {
            Some(p) => match self.rules.gap(now - p.t) {
                Gap::TooClose => return,
                Gap::Continues => false,
                Gap::Breaks => true,
            },
            None => true,
        };
        if let Some(p) = self.pending {
            self.input.integrate_to(now);
            let u = self.input.finish(p.t, now);
            self.buffer.push(p.t, &self.pend_x, u, p.segment_start);
            self.closed = true;
        }
        self.pend_x.copy_from_slice(x);
        self.pending = Some(Pending {
            t: now,
            segment_start: gap_break || self.break_segment,
        });
        self.break_segment = false;
        self.input.restart(now);
        if !keep_all {
            self.buffer.trim_before(now - window_s - self.rules.dt());
        }
    }

    /// A tick at `now` sent command `u`: integrate the input so far, then schedule the plant's
    /// switch to `u` one actuation latency from now (after a switch still pending from the
    /// last tick, which is due first).
    pub fn on_command(&mut self, now: f64, u: &[f64]) {
        if self.recording {
            self.input.integrate_to(now);
        }
        if self.input.t_switch.take().is_some() {
            self.input.in_effect.copy_from_slice(&self.input.next);
        }
        if self.recording && self.actuation_latency > 0.0 {
            self.input.next.copy_from_slice(u);
            self.input.t_switch = Some(now + self.actuation_latency);
        } else {
            self.input.in_effect.copy_from_slice(u);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gap_rules() {
        let r = PairingRules::new(0.01);
        assert_eq!(r.gap(0.0049), Gap::TooClose);
        assert_eq!(r.gap(0.005), Gap::Continues);
        assert_eq!(r.gap(0.015), Gap::Continues);
        assert_eq!(r.gap(0.0151), Gap::Breaks);
        assert_eq!(r.actuation_latency(0.001), 0.001);
        assert_eq!(r.actuation_latency(0.2), 0.005);
        assert_eq!(r.actuation_latency(-1.0), 0.0);
        assert_eq!(r.actuation_latency(f64::NAN), 0.0);
    }

    #[test]
    fn input_average_follows_the_switch_after_the_latency() {
        // dt 10 ms, latency 2 ms: a command sent at 10 ms acts from 12 ms
        let mut p = DataPairing::new(1, 1, 0.01, 16, &[0.0]);
        p.set_actuation_latency(0.002);
        p.start();
        p.on_state(0.0, &[0.0], 1.0, false);
        p.on_command(0.0, &[1.0]); // acts from 2 ms
        p.on_state(0.01, &[1.0], 1.0, false);
        p.on_command(0.01, &[3.0]); // acts from 12 ms
        p.on_state(0.02, &[2.0], 1.0, false);
        p.stop(); // closes the segment with the open sample
        let d = p.buffer().dataset(f64::NEG_INFINITY, f64::INFINITY);
        assert_eq!(d.len(), 2);
        // [0, 10): 0 for 2 ms, 1 for 8 ms; [10, 20): 1 for 2 ms, 3 for 8 ms
        let u: Vec<f64> = d.pairs().map(|(_, u, _)| u[0]).collect();
        assert!((u[0] - 0.8).abs() < 1e-12, "{u:?}");
        assert!((u[1] - 2.6).abs() < 1e-12, "{u:?}");
    }

    #[test]
    fn a_hole_breaks_the_segment_and_close_samples_are_skipped() {
        let mut p = DataPairing::new(1, 1, 0.01, 16, &[0.0]);
        p.start();
        for (t, x) in [
            (0.0, 0.0),
            (0.01, 1.0),
            (0.012, 9.0),
            (0.02, 2.0),
            (0.05, 3.0),
        ] {
            p.on_state(t, &[x], 1.0, false);
            p.on_command(t, &[1.0]);
        }
        p.stop();
        let d = p.buffer().dataset(f64::NEG_INFINITY, f64::INFINITY);
        // 0 -> 1 -> 2 (9.0 skipped), then 3.0 alone in a new segment
        assert_eq!(d.len(), 2);
        assert_eq!(d.segments(), 2);
    }
}
