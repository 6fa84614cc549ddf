//! A small fixed-capacity queue, so that a step that reports events allocates nothing.
//!
//! A push beyond the capacity is never silent: the queue counts it (`dropped`) for the shell to
//! log, and the supervisor, whose capacity is proven enough, debug-asserts it never happens.

#[derive(Debug, Clone)]
pub struct Queue<T: Copy, const N: usize> {
    items: [Option<T>; N],
    len: usize,
    dropped: u32,
}

impl<T: Copy, const N: usize> Default for Queue<T, N> {
    fn default() -> Self {
        Self {
            items: [None; N],
            len: 0,
            dropped: 0,
        }
    }
}

impl<T: Copy, const N: usize> Queue<T, N> {
    pub const CAPACITY: usize = N;

    /// Append `e`; when full, count it as dropped instead.
    pub fn push(&mut self, e: T) {
        match self.items.get_mut(self.len) {
            Some(slot) => {
                *slot = Some(e);
                self.len += 1;
            }
            None => self.dropped = self.dropped.saturating_add(1),
        }
    }
    pub fn iter(&self) -> impl Iterator<Item = &T> {
        self.items[..self.len].iter().flatten()
    }
    pub fn len(&self) -> usize {
        self.len
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    /// Events that did not fit.
    pub fn dropped(&self) -> u32 {
        self.dropped
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_order_up_to_capacity_and_counts_the_rest() {
        let mut q = Queue::<u8, 3>::default();
        assert!(q.is_empty());
        for i in 0..5 {
            q.push(i);
        }
        assert_eq!(q.iter().copied().collect::<Vec<_>>(), [0, 1, 2]);
        assert_eq!((q.len(), q.dropped()), (3, 2));
    }
}
