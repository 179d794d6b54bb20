//! Fixed-capacity FIFO ring buffer: the storage behind the per-context episode-score buffers
//! B_j(z) (paper Eq. 8, "the latest N = 128 episode scores") and the per-(context, event) replay
//! buffers (Sec. 2.5, 64 realizations).
//!
//! Items keep their *physical* slot until they are overwritten, so a slot index handed to the
//! JAX side in a plan (`evt_payload[…, r, :]`) names the same realization until `capacity` newer
//! ones have been pushed after it.

use serde::{Deserialize, Serialize};

/// A FIFO ring of at most `capacity` items; pushing into a full ring evicts the oldest item.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Ring<T> {
    capacity: usize,
    /// Physical slots `0..len`; `len ≤ capacity`.
    items: Vec<T>,
    /// The slot the next push writes (the oldest item once the ring is full).
    next: usize,
}

impl<T> Ring<T> {
    /// An empty ring. `capacity` must be ≥ 1 (checked by the curriculum config).
    pub fn new(capacity: usize) -> Self {
        Ring { capacity, items: Vec::new(), next: 0 }
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }

    pub fn len(&self) -> usize {
        self.items.len()
    }

    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    /// Append `item`, evicting the oldest one when the ring is full.
    pub fn push(&mut self, item: T) {
        if self.items.len() < self.capacity {
            self.items.push(item);
        } else {
            self.items[self.next] = item;
        }
        self.next = (self.next + 1) % self.capacity;
    }

    /// [`Self::push`] of the item `fill` writes: into the slot of the item it evicts when the ring
    /// is full (`Some(oldest)`, to overwrite in place, keeping its allocations), else into a new
    /// one (`None`: `fill` returns the item).
    pub fn push_with(&mut self, fill: impl FnOnce(Option<&mut T>) -> Option<T>) {
        if self.items.len() < self.capacity {
            if let Some(item) = fill(None) {
                self.items.push(item);
            } else {
                return;
            }
        } else {
            fill(Some(&mut self.items[self.next]));
        }
        self.next = (self.next + 1) % self.capacity;
    }

    /// The item in physical slot `slot`, if filled.
    pub fn get_mut(&mut self, slot: usize) -> Option<&mut T> {
        self.items.get_mut(slot)
    }

    /// The filled slots in physical order (slot index = position).
    pub fn slots(&self) -> &[T] {
        &self.items
    }

    /// The items from oldest to newest.
    pub fn iter_fifo(&self) -> impl Iterator<Item = &T> {
        let split = if self.items.len() < self.capacity { 0 } else { self.next };
        self.items[split..].iter().chain(self.items[..split].iter())
    }

    /// Whether a deserialized ring is internally consistent.
    pub fn is_consistent(&self) -> bool {
        self.capacity >= 1
            && self.items.len() <= self.capacity
            && self.next < self.capacity
            && (self.items.len() == self.capacity || self.next == self.items.len())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fifo_order_and_eviction() {
        let mut ring = Ring::new(3);
        assert!(ring.is_empty());
        for x in 1..=3 {
            ring.push(x);
        }
        assert_eq!(ring.iter_fifo().copied().collect::<Vec<_>>(), vec![1, 2, 3]);
        assert_eq!(ring.slots(), &[1, 2, 3]);
        ring.push(4); // evicts 1, written into its slot 0
        assert_eq!(ring.slots(), &[4, 2, 3]);
        assert_eq!(ring.iter_fifo().copied().collect::<Vec<_>>(), vec![2, 3, 4]);
        ring.push(5);
        ring.push(6);
        ring.push(7); // evicts 4 again from slot 0
        assert_eq!(ring.slots(), &[7, 5, 6]);
        assert_eq!(ring.iter_fifo().copied().collect::<Vec<_>>(), vec![5, 6, 7]);
        assert_eq!(ring.len(), 3);
        assert!(ring.is_consistent());
    }

    #[test]
    fn partially_filled_ring_is_consistent_and_in_order() {
        let mut ring = Ring::new(4);
        ring.push('a');
        ring.push('b');
        assert_eq!(ring.iter_fifo().copied().collect::<String>(), "ab");
        assert!(ring.is_consistent());
        let broken: Ring<char> = Ring { capacity: 4, items: vec!['a'], next: 3 };
        assert!(!broken.is_consistent());
    }
}
