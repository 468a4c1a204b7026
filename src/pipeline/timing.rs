//! Wall time per stage: the one place the pipeline reads the clock.
//!
//! Times travel beside the results, never inside them: two runs of the same inputs give
//! equal results (`PartialEq`) and different times. The `*_timed` entry points of
//! [`super`] take a [`StageTimes`] to add to; the others discard theirs.

use std::time::Instant;

/// Milliseconds per named stage, in the order first recorded; a stage recorded again adds.
#[derive(Debug, Clone, Default)]
pub struct StageTimes {
    stages: Vec<(&'static str, f64)>,
}

/// A point in time to measure a span from ([`StageTimes::since`]).
#[derive(Debug, Clone, Copy)]
pub struct Mark(Instant);

impl Mark {
    /// Now.
    pub fn now() -> Self {
        Mark(Instant::now())
    }
    /// Milliseconds since this mark.
    pub fn ms(&self) -> f64 {
        self.0.elapsed().as_secs_f64() * 1e3
    }
}

impl StageTimes {
    /// No stage yet.
    pub fn new() -> Self {
        Self::default()
    }
    /// Run `f`, adding its wall time to `stage`.
    pub fn time<T>(&mut self, stage: &'static str, f: impl FnOnce() -> T) -> T {
        let m = Mark::now();
        let r = f();
        self.add(stage, m.ms());
        r
    }
    /// Add the time since `m` to `stage`.
    pub fn since(&mut self, stage: &'static str, m: Mark) {
        self.add(stage, m.ms());
    }
    /// Add `ms` to `stage`.
    pub fn add(&mut self, stage: &'static str, ms: f64) {
        match self.stages.iter_mut().find(|s| s.0 == stage) {
            Some(s) => s.1 += ms,
            None => self.stages.push((stage, ms)),
        }
    }
    /// Add every stage of `other` (work done elsewhere, e.g. on another thread).
    pub fn absorb(&mut self, other: &StageTimes) {
        for &(k, v) in &other.stages {
            self.add(k, v);
        }
    }
    /// The time of `stage`, if recorded.
    pub fn get(&self, stage: &str) -> Option<f64> {
        self.stages.iter().find(|s| s.0 == stage).map(|s| s.1)
    }
    /// Every stage and its time, in order.
    pub fn iter(&self) -> impl Iterator<Item = (&'static str, f64)> + '_ {
        self.stages.iter().copied()
    }
    /// Whether nothing was recorded.
    pub fn is_empty(&self) -> bool {
        self.stages.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stages_keep_their_order_and_repeats_add() {
        let mut t = StageTimes::new();
        t.add("a", 1.0);
        t.add("b", 2.0);
        t.add("a", 0.5);
        let mut o = StageTimes::new();
        o.add("c", 3.0);
        o.add("b", 1.0);
        t.absorb(&o);
        let v: Vec<_> = t.iter().collect();
        assert_eq!(v, vec![("a", 1.5), ("b", 3.0), ("c", 3.0)]);
        assert_eq!(t.get("c"), Some(3.0));
        assert_eq!(t.get("d"), None);
        assert_eq!(t.time("d", || 7), 7);
        assert!(t.get("d").is_some_and(|ms| ms >= 0.0));
    }
}
