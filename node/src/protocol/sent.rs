//! The order a sender sent its frames in, from the stamps it put on them.
//!
//! A sender's frames of one tick nearly always arrive in the order sent, but
//! not always: the kernel may defer a loopback delivery to the other CPU's
//! receive backlog, and a later frame of the same sender then overtakes it
//! (seen over UDP on loaded 2-core machines, more often while a node polls
//! the bus). Where the transport carries the sender's stamps
//! ([`RxFrame::sent`](evsil_dbc::RxFrame::sent): UDP, which evsil stamps in
//! the order sent) the order can be put back. Both observers of a tick use
//! this one rule: the recorder for the order of the log
//! ([`super::order`]) and each node's gate for the order its tick sees the
//! peer's frames in ([`super::gate`]), so that a tick's result does not depend
//! on how the kernel delivered them (a `VCU_StatusAuth` that overtook its
//! `VCU_Status` would fail SecOC). SocketCAN carries no stamps: there the
//! order of arrival stays.
//!
//! Stamps are untrusted (a peer may stamp anything): they are believed only
//! when they can be the order sent, that is when every frame is stamped and
//! stamped before the sender's marker that closes its tick.

use evsil_dbc::Timestamp;

/// True if the stamps `sent` (one sender's frames, its marker aside) can be
/// the order it sent them in, up to its marker stamped `marker`: the marker
/// and every frame stamped, every frame before the marker.
pub fn stamped_before(mut sent: impl Iterator<Item = Option<Timestamp>>, marker: Option<Timestamp>) -> bool {
    marker.is_some_and(|m| sent.all(|t| t.is_some_and(|t| t < m)))
}

/// True if the stamps are in order (equal stamps count as in order).
fn ascending(mut sent: impl Iterator<Item = Option<Timestamp>>) -> bool {
    let Some(mut last) = sent.next() else { return true };
    sent.all(|t| {
        let ok = last <= t;
        last = t;
        ok
    })
}

/// Puts one sender's frames of a tick (its marker aside) into the order it
/// stamped them, when the stamps can say it ([`stamped_before`] with the
/// marker's stamp `marker`); frames with equal stamps keep their order of
/// arrival. Otherwise nothing moves. True if a frame moved.
pub fn into_sent_order<T>(
    frames: &mut [T],
    sent: impl Fn(&T) -> Option<Timestamp>,
    marker: Option<Timestamp>,
) -> bool {
    if ascending(frames.iter().map(&sent)) || !stamped_before(frames.iter().map(&sent), marker) {
        return false;
    }
    frames.sort_by_key(|f| sent(f));
    true
}

/// [`into_sent_order`] for the items that `of_sender` picks among others (a
/// node's tick also holds a tester's requests), in the places those items
/// hold: the other items stay where they are. True if an item moved.
///
/// Allocates only when the stamps can be believed and something is out of
/// order (rarely).
pub fn picked_into_sent_order<T: Copy>(
    items: &mut [T],
    of_sender: impl Fn(&T) -> bool,
    sent: impl Fn(&T) -> Option<Timestamp>,
    marker: Option<Timestamp>,
) -> bool {
    let stamps = || items.iter().filter(|i| of_sender(i)).map(&sent);
    if ascending(stamps()) || !stamped_before(stamps(), marker) {
        return false;
    }
    let places: Vec<usize> = items.iter().enumerate().filter(|(_, i)| of_sender(i)).map(|(p, _)| p).collect();
    let mut picked: Vec<T> = items.iter().filter(|i| of_sender(i)).copied().collect();
    picked.sort_by_key(|i| sent(i));
    for (place, item) in places.into_iter().zip(picked) {
        if let Some(slot) = items.get_mut(place) {
            *slot = item;
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(ns: u64) -> Option<Timestamp> {
        Some(Timestamp(ns))
    }

    /// (name, is the sender's, stamp)
    type Item = (char, bool, Option<Timestamp>);

    fn run(items: &mut [Item], marker: Option<Timestamp>) -> bool {
        picked_into_sent_order(items, |i| i.1, |i| i.2, marker)
    }

    fn names(items: &[Item]) -> String {
        items.iter().map(|i| i.0).collect()
    }

    #[test]
    fn overtaken_frames_are_put_back_and_others_stay_in_place() {
        // A tester's request (x) between the sender's frames, which came c, a, b.
        let mut items = [('c', true, t(3)), ('x', false, None), ('a', true, t(1)), ('b', true, t(2))];
        assert!(run(&mut items, t(10)));
        assert_eq!(names(&items), "axbc");
    }

    #[test]
    fn frames_in_order_do_not_move() {
        let mut items = [('a', true, t(1)), ('b', true, t(1)), ('c', true, t(2))];
        assert!(!run(&mut items, t(10)));
        assert_eq!(names(&items), "abc");
    }

    #[test]
    fn stamps_that_cannot_be_the_order_sent_are_not_believed() {
        // One frame unstamped, one stamped after the marker, no marker stamp.
        for (items, marker) in [
            ([('b', true, t(2)), ('a', true, None)], t(10)),
            ([('b', true, t(20)), ('a', true, t(1))], t(10)),
            ([('b', true, t(2)), ('a', true, t(1))], None),
        ] {
            let mut items = items;
            assert!(!run(&mut items, marker));
            assert_eq!(names(&items), "ba");
        }
    }

    #[test]
    fn a_whole_part_is_sorted_in_place() {
        let mut items = [('c', true, t(3)), ('a', true, t(1)), ('b', true, t(2))];
        assert!(into_sent_order(&mut items, |i| i.2, t(4)));
        assert_eq!(names(&items), "abc");
    }

    #[test]
    fn equal_stamps_keep_their_order_of_arrival() {
        let mut items = [('b', true, t(5)), ('c', true, t(5)), ('a', true, t(1))];
        assert!(run(&mut items, t(10)));
        assert_eq!(names(&items), "abc");
    }
}
