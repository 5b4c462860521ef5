//! What the controller counts about its inputs: refused messages by cause, and accepted ones
//! that deserve a word (a reference far outside the data, messages faster than the loop,
//! stamps from another clock).
//!
//! Hostile or broken peers are a fact of a shared DDS domain: a flood, a publisher of another
//! type on the same topic, a second writer of `state`, a sensor whose clock jumps. None of them
//! may stop the loop, and none may pass silently: each is counted here, by cause, and the
//! counts go into `status` (the total), `/diagnostics` and the summary (by cause). One
//! definition ([`Reject`], [`Rejections::pairs`]) drives all three.

use serde::{Deserialize, Serialize};

/// Why a message was refused (it never reaches the buffer or the law).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reject {
    /// Not decodable as the topic's type, or without the configured fields.
    Undecodable,
    /// The wrong number of values.
    WrongLength,
    /// NaN or infinity.
    NonFinite,
    /// A state sampled before the one already taken (its stamp went backwards).
    OutOfOrder,
    /// A state from a second writer while the one in use is alive.
    ForeignWriter,
    /// A reference trajectory that cannot be followed.
    BadTrajectory,
}

/// Refused messages by cause ([`Reject`]).
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Rejections {
    /// [`Reject::Undecodable`].
    pub undecodable: u64,
    /// [`Reject::WrongLength`].
    pub wrong_length: u64,
    /// [`Reject::NonFinite`].
    pub non_finite: u64,
    /// [`Reject::OutOfOrder`].
    pub out_of_order: u64,
    /// [`Reject::ForeignWriter`].
    pub foreign_writer: u64,
    /// [`Reject::BadTrajectory`].
    pub bad_trajectory: u64,
}

impl Rejections {
    /// Count one refusal.
    pub fn count(&mut self, why: Reject) {
        *self.slot(why) += 1;
    }
    fn slot(&mut self, why: Reject) -> &mut u64 {
        match why {
            Reject::Undecodable => &mut self.undecodable,
            Reject::WrongLength => &mut self.wrong_length,
            Reject::NonFinite => &mut self.non_finite,
            Reject::OutOfOrder => &mut self.out_of_order,
            Reject::ForeignWriter => &mut self.foreign_writer,
            Reject::BadTrajectory => &mut self.bad_trajectory,
        }
    }
    /// Every cause with its count, under the names of the summary's keys.
    pub fn pairs(&self) -> [(&'static str, u64); 6] {
        [
            ("undecodable", self.undecodable),
            ("wrong_length", self.wrong_length),
            ("non_finite", self.non_finite),
            ("out_of_order", self.out_of_order),
            ("foreign_writer", self.foreign_writer),
            ("bad_trajectory", self.bad_trajectory),
        ]
    }
    /// All refusals.
    pub fn total(&self) -> u64 {
        self.pairs().iter().map(|(_, n)| n).sum()
    }
}

/// Accepted messages worth counting.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct InputNotes {
    /// States whose header stamp or source timestamp was no sample time of this host's clock
    /// (ahead of it, or a second or more behind): taken at their receive time.
    pub stamp_unusable: u64,
    /// States that came less than half a period after the one before (from the writer in
    /// use): used by the law, not as data (the buffer keeps one sample per period).
    pub state_over_rate: u64,
    /// References that came less than half a period after the one before: each replaces the
    /// last, so a flood costs a decode each and no more.
    pub reference_over_rate: u64,
    /// Setpoints (or trajectory points) far outside the outputs seen in the data
    /// ([`DataBox::far_outside`]): followed, with saturated commands, and reported.
    pub reference_outside_data: u64,
    /// States queued before the node's loop started, older than the newest of them: skipped
    /// (a process that sets up many loops leaves each a backlog).
    #[serde(default)]
    pub state_queued_at_start: u64,
}

impl InputNotes {
    /// Every note with its count, under the names of the summary's keys.
    pub fn pairs(&self) -> [(&'static str, u64); 5] {
        [
            ("stamp_unusable", self.stamp_unusable),
            ("state_over_rate", self.state_over_rate),
            ("reference_over_rate", self.reference_over_rate),
            ("reference_outside_data", self.reference_outside_data),
            ("state_queued_at_start", self.state_queued_at_start),
        ]
    }
}

/// The box of the outputs `y = h(x)` of every state taken: where the data has been, so where
/// the model is an interpolation rather than a guess.
#[derive(Clone, Debug)]
pub struct DataBox {
    min: Vec<f64>,
    max: Vec<f64>,
    seen: bool,
}

impl DataBox {
    /// An empty box of `k` outputs.
    pub fn new(k: usize) -> Self {
        Self {
            min: vec![f64::INFINITY; k],
            max: vec![f64::NEG_INFINITY; k],
            seen: false,
        }
    }
    /// Take in the output of a state (non-finite values are skipped).
    pub fn update(&mut self, y: &[f64]) {
        for ((lo, hi), v) in self.min.iter_mut().zip(&mut self.max).zip(y) {
            if v.is_finite() {
                *lo = lo.min(*v);
                *hi = hi.max(*v);
                self.seen = true;
            }
        }
    }
    /// The first output of `r` (values of `k` outputs, one point or row-major points) that
    /// lies outside the box by more than the box's own width on that output (and by more
    /// than 1 when the width is smaller): `(index, value, lo, hi)` with the box's bounds.
    pub fn far_outside(&self, r: &[f64]) -> Option<(usize, f64, f64, f64)> {
        let k = self.min.len();
        if !self.seen || k == 0 {
            return None;
        }
        r.iter().enumerate().find_map(|(i, &v)| {
            let j = i % k;
            let (lo, hi) = (self.min[j], self.max[j]);
            let margin = (hi - lo).max(1.0);
            let far = lo.is_finite() && (v < lo - margin || v > hi + margin);
            far.then_some((j, v, lo, hi))
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_cause_is_counted_in_its_own_slot_and_in_the_total() {
        let mut r = Rejections::default();
        let all = [
            Reject::Undecodable,
            Reject::WrongLength,
            Reject::NonFinite,
            Reject::OutOfOrder,
            Reject::ForeignWriter,
            Reject::BadTrajectory,
        ];
        for (i, why) in all.iter().enumerate() {
            for _ in 0..=i {
                r.count(*why);
            }
        }
        let counts: Vec<u64> = r.pairs().iter().map(|(_, n)| *n).collect();
        assert_eq!(counts, vec![1, 2, 3, 4, 5, 6]);
        assert_eq!(r.total(), 21);
    }

    #[test]
    fn a_reference_is_far_outside_beyond_the_box_width() {
        let mut b = DataBox::new(2);
        assert_eq!(
            b.far_outside(&[1e9, 0.0]),
            None,
            "no data yet: nothing to judge"
        );
        b.update(&[0.0, -2.0]);
        b.update(&[3.0, 2.0]);
        b.update(&[f64::NAN, 0.0]);
        assert_eq!(b.far_outside(&[6.0, -6.0]), None, "at the margin");
        assert_eq!(b.far_outside(&[6.1, 0.0]), Some((0, 6.1, 0.0, 3.0)));
        assert_eq!(
            b.far_outside(&[0.0, 0.0, 0.0, -6.5]),
            Some((1, -6.5, -2.0, 2.0))
        );
    }
}
