//! Transport delay: what was sent comes out, in order, once its release time has come. The one
//! delay line of the simulators: the SITL's link (wall-clock `Instant`s, or vehicle microseconds
//! in lockstep) and the integration tests' round trip (control periods). No clock inside: the
//! caller says what time it is.
use std::collections::VecDeque;

#[derive(Debug, Clone)]
pub struct DelayLine<K, T> {
    /// (release time, item), in the order sent; release times never decrease.
    queue: VecDeque<(K, T)>,
}

impl<K: PartialOrd + Copy, T> Default for DelayLine<K, T> {
    fn default() -> Self {
        Self::with_capacity(0)
    }
}

impl<K: PartialOrd + Copy, T> DelayLine<K, T> {
    pub fn with_capacity(n: usize) -> Self {
        Self {
            queue: VecDeque::with_capacity(n),
        }
    }

    /// Send `item`, to come out at `release` (not before anything sent earlier).
    pub fn push(&mut self, release: K, item: T) {
        self.queue.push_back((release, item));
    }

    /// The oldest item, if its release time has come by `now`.
    pub fn pop_due(&mut self, now: K) -> Option<T> {
        match self.queue.front() {
            Some((t, _)) if *t <= now => self.queue.pop_front().map(|(_, x)| x),
            _ => None,
        }
    }

    /// Take out everything due by `now`; the newest of it (what a receiver that keeps only the
    /// latest value holds), or None if nothing was due.
    pub fn latest_due(&mut self, now: K) -> Option<T> {
        let mut last = None;
        while let Some(x) = self.pop_due(now) {
            last = Some(x);
        }
        last
    }

    /// When the oldest item is due (what a caller sleeps until).
    pub fn next_release(&self) -> Option<K> {
        self.queue.front().map(|(t, _)| *t)
    }

    /// The oldest item still on its way.
    pub fn front(&self) -> Option<&T> {
        self.queue.front().map(|(_, x)| x)
    }

    /// Take out the oldest item, due or not.
    pub fn pop_front(&mut self) -> Option<T> {
        self.queue.pop_front().map(|(_, x)| x)
    }

    pub fn len(&self) -> usize {
        self.queue.len()
    }

    pub fn is_empty(&self) -> bool {
        self.queue.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn items_come_out_in_order_once_due_and_not_before() {
        let mut d = DelayLine::default();
        d.push(10u64, 'a');
        d.push(20, 'b');
        d.push(20, 'c');
        assert_eq!(d.pop_due(9), None);
        assert_eq!(d.pop_due(10), Some('a'));
        assert_eq!(d.pop_due(19), None);
        assert_eq!(d.next_release(), Some(20));
        assert_eq!(d.front(), Some(&'b'));
        assert_eq!(d.latest_due(25), Some('c'));
        assert!(d.is_empty());
        assert_eq!(d.latest_due(30), None);
    }

    #[test]
    fn a_delay_of_n_periods_gives_back_the_command_of_n_periods_ago() {
        let mut d = DelayLine::default();
        let delay = 3u64;
        let mut out = Vec::new();
        for k in 0..8u64 {
            d.push(k + delay, k);
            out.push(d.latest_due(k));
        }
        let want: Vec<Option<u64>> = (0..8).map(|k: u64| k.checked_sub(delay)).collect();
        assert_eq!(out, want);
        assert_eq!(d.len(), 3);
    }
}
