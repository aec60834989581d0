//! Episodes, frames and the 1 kHz windows: the pure part of the export, on the master's clock.
//!
//! Why windows on a slot grid rather than "every 1000/fps ticks": a frame must stand for a
//! fixed span of the master's clock (LeRobot assumes `timestamp = frame_index / fps`), yet
//! the haptic loop's ticks jitter, a late tick can follow a missed one, and a recorder whose
//! queue was full drops a sample. Each tick of an episode is given a slot of the 1 ms grid
//! that starts at the episode's start: the nearest grid point, or the slot after the
//! previous tick's when that one is taken. So no tick is ever dropped or written twice, and
//! a slot no tick reached (a gap) is filled with the sample before it and marked invalid in
//! the window's mask. Frame `k` holds slots `k·W .. (k+1)·W` (`W = 1000 / fps`); its instant,
//! at which the slower channels (the arm's state, the command) are sampled, is its last
//! slot: a frame never holds a sample from after its instant.

/// The haptic loop's period, and the width of a slot, ns.
pub const SLOT_NS: u64 = 1_000_000;

/// One episode: a span of the master's clock, `[start_ns, end_ns)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EpisodeSpan {
    /// First instant, ns (master clock).
    pub start_ns: u64,
    /// End (exclusive), ns (master clock).
    pub end_ns: u64,
}

impl EpisodeSpan {
    /// Frames of `slots_per_frame` slots that cover the span (a last, partial frame
    /// included: its missing slots are masked).
    pub fn frames(&self, slots_per_frame: usize) -> usize {
        let slots = self.end_ns.saturating_sub(self.start_ns).div_ceil(SLOT_NS) as usize;
        slots.div_ceil(slots_per_frame)
    }

    /// The instant of frame `k`: the time of its last slot, ns (master clock).
    pub fn frame_instant_ns(&self, k: usize, slots_per_frame: usize) -> u64 {
        self.start_ns + ((k + 1) * slots_per_frame - 1) as u64 * SLOT_NS
    }

    /// The time of slot `s`, ns (master clock).
    pub fn slot_ns(&self, s: usize) -> u64 {
        self.start_ns + s as u64 * SLOT_NS
    }
}

/// The spans in which the operator was engaged, from the engagement changes (time, engaged),
/// sorted by time; an engagement still open at the end closes at `end_ns`.
pub fn engaged_spans(changes: &[(u64, bool)], end_ns: u64) -> Vec<EpisodeSpan> {
    let mut cutter = SpanCutter::default();
    changes.iter().for_each(|&(t, e)| cutter.change(t, e));
    cutter.finish(end_ns)
}

/// [`engaged_spans`] fed one change at a time, as a recording is read.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct SpanCutter {
    open: Option<u64>,
    spans: Vec<EpisodeSpan>,
}

impl SpanCutter {
    /// The next change (time, engaged), in time order.
    pub fn change(&mut self, t_ns: u64, engaged: bool) {
        match (self.open, engaged) {
            (None, true) => self.open = Some(t_ns),
            (Some(start), false) => {
                if t_ns > start {
                    self.spans.push(EpisodeSpan {
                        start_ns: start,
                        end_ns: t_ns,
                    });
                }
                self.open = None;
            }
            _ => {}
        }
    }

    /// The spans, an engagement still open closing at `end_ns`.
    pub fn finish(mut self, end_ns: u64) -> Vec<EpisodeSpan> {
        if let Some(start) = self.open {
            if end_ns > start {
                self.spans.push(EpisodeSpan {
                    start_ns: start,
                    end_ns,
                });
            }
        }
        self.spans
    }
}

/// What [`walk_episode`] asks of the ticks and tells of the slots, so the slot rule is
/// applied as the ticks stream by (the exporter) or over a list (the tests).
pub trait EpisodeWalk {
    /// The error of the tick source.
    type Error;
    /// The time of the next tick not yet taken (master clock), if any.
    fn next_tick_ns(&mut self) -> Result<Option<u64>, Self::Error>;
    /// Takes that tick: it fills the current slot.
    fn take_tick(&mut self) -> Result<(), Self::Error>;
    /// Slot `slot` is done: `filled` when a tick was taken for it.
    fn slot(&mut self, slot: usize, filled: bool) -> Result<(), Self::Error>;
    /// Frame `frame` (its last slot done) is done.
    fn frame(&mut self, frame: usize) -> Result<(), Self::Error>;
}

/// Walks one episode slot by slot and frame by frame, placing its ticks by the rule of
/// [`SlotMap::assign`] (the nearest slot, or the one after the previous tick's; ticks beyond
/// the last slot extend the episode by whole frames) as they come: the walk needs only the
/// next tick, never the episode's. The ticks before `span.start_ns` must have been taken
/// away; those from `span.end_ns` on are left. Returns the frames walked.
pub fn walk_episode<W: EpisodeWalk>(
    span: EpisodeSpan,
    slots_per_frame: usize,
    walk: &mut W,
) -> Result<usize, W::Error> {
    let w = slots_per_frame;
    let mut slots = span.frames(w) * w;
    let mut next_free = 0usize;
    let mut frame = 0usize;
    let in_span = |t: Option<u64>| t.filter(|&t| t >= span.start_ns && t < span.end_ns);
    loop {
        if frame * w >= slots {
            if in_span(walk.next_tick_ns()?).is_none() {
                return Ok(frame);
            }
            slots += w;
        }
        for slot in frame * w..(frame + 1) * w {
            let filled = match in_span(walk.next_tick_ns()?) {
                Some(t) => {
                    let nearest = ((t - span.start_ns + SLOT_NS / 2) / SLOT_NS) as usize;
                    nearest.max(next_free) == slot
                }
                None => false,
            };
            if filled {
                walk.take_tick()?;
                next_free = slot + 1;
            }
            walk.slot(slot, filled)?;
        }
        walk.frame(frame)?;
        frame += 1;
    }
}

/// Where the ticks of one episode went: a slot for each tick inside the span.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SlotMap {
    /// Slots of the episode (frames × slots per frame).
    pub slots: usize,
    /// For each slot, the index (into the session's ticks) of the tick in it, if any.
    pub tick_of_slot: Vec<Option<usize>>,
}

impl SlotMap {
    /// Places the ticks whose times (sorted, master clock) fall in `span` on its slot grid,
    /// `slots_per_frame` slots a frame. A tick goes to the nearest slot, or to the one after
    /// the previous tick's when that is not later; ticks beyond the last slot (a run of late
    /// ticks at the very end) extend the episode by whole frames, so none is left out.
    pub fn assign(tick_ns: &[u64], span: EpisodeSpan, slots_per_frame: usize) -> SlotMap {
        let first = tick_ns.partition_point(|&t| t < span.start_ns);
        let last = tick_ns.partition_point(|&t| t < span.end_ns);
        let mut slots = span.frames(slots_per_frame) * slots_per_frame;
        let mut tick_of_slot = vec![None; slots];
        let mut next_free = 0usize;
        for (i, &t) in tick_ns.iter().enumerate().take(last).skip(first) {
            let nearest = ((t - span.start_ns + SLOT_NS / 2) / SLOT_NS) as usize;
            let slot = nearest.max(next_free);
            while slot >= slots {
                slots += slots_per_frame;
                tick_of_slot.resize(slots, None);
            }
            tick_of_slot[slot] = Some(i);
            next_free = slot + 1;
        }
        SlotMap {
            slots,
            tick_of_slot,
        }
    }

    /// Frames of the episode.
    pub fn frames(&self, slots_per_frame: usize) -> usize {
        self.slots / slots_per_frame
    }

    /// The window of `N` values per slot over every slot, frame after frame: each slot holds
    /// its tick's value, or the previous slot's when it has none (the first tick's before
    /// any), so a gap reads as a held sample; [`SlotMap::valid_mask`] says which are real.
    pub fn window<const N: usize>(&self, value: impl Fn(usize) -> [f32; N]) -> Vec<f32> {
        let first = self.tick_of_slot.iter().flatten().next().map(|&i| value(i));
        let mut held = first.unwrap_or([0.0; N]);
        let mut out = Vec::with_capacity(self.slots * N);
        for tick in &self.tick_of_slot {
            if let Some(i) = tick {
                held = value(*i);
            }
            out.extend_from_slice(&held);
        }
        out
    }

    /// 1 for a slot a tick reached, 0 for a gap.
    pub fn valid_mask(&self) -> Vec<f32> {
        self.tick_of_slot
            .iter()
            .map(|t| if t.is_some() { 1.0 } else { 0.0 })
            .collect()
    }

    /// The tick of the latest slot at or before `slot` that a tick reached.
    pub fn latest_tick(&self, slot: usize) -> Option<usize> {
        self.tick_of_slot[..=slot.min(self.slots - 1)]
            .iter()
            .rev()
            .flatten()
            .next()
            .copied()
    }
}

/// The index of the latest item whose time (`key`, sorted ascending) is at or before `t_ns`.
pub fn latest_at<T>(items: &[T], t_ns: u64, key: impl Fn(&T) -> u64) -> Option<usize> {
    items.partition_point(|x| key(x) <= t_ns).checked_sub(1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const MS: u64 = SLOT_NS;

    #[test]
    fn engagement_changes_become_spans_and_an_open_one_closes_at_the_end() {
        let spans = engaged_spans(
            &[(5, false), (10, true), (12, true), (30, false), (40, true)],
            50,
        );
        assert_eq!(
            spans,
            vec![
                EpisodeSpan {
                    start_ns: 10,
                    end_ns: 30
                },
                EpisodeSpan {
                    start_ns: 40,
                    end_ns: 50
                }
            ]
        );
    }

    #[test]
    fn a_regular_loop_fills_every_slot_in_order() {
        let span = EpisodeSpan {
            start_ns: 7 * MS,
            end_ns: 7 * MS + 100 * MS,
        };
        let ticks: Vec<u64> = (0..200).map(|i| i * MS + 3).collect();
        let map = SlotMap::assign(&ticks, span, 20);
        assert_eq!(map.slots, 100);
        for (s, t) in map.tick_of_slot.iter().enumerate() {
            assert_eq!(*t, Some(7 + s));
        }
        assert_eq!(span.frame_instant_ns(0, 20), 7 * MS + 19 * MS);
    }

    #[test]
    fn a_gap_is_held_and_masked_and_a_late_tick_takes_the_next_slot() {
        let span = EpisodeSpan {
            start_ns: 0,
            end_ns: 10 * MS,
        };
        // Slot 3 missed; ticks 5 and 6 arrive together (the second one late).
        let ticks = [
            0,
            MS,
            2 * MS,
            4 * MS,
            5 * MS,
            5 * MS + 100,
            7 * MS,
            8 * MS,
            9 * MS,
        ];
        let map = SlotMap::assign(&ticks, span, 5);
        assert_eq!(
            map.tick_of_slot,
            vec![
                Some(0),
                Some(1),
                Some(2),
                None,
                Some(3),
                Some(4),
                Some(5),
                Some(6),
                Some(7),
                Some(8)
            ]
        );
        let w = map.window(|i| [i as f32]);
        assert_eq!(w, vec![0.0, 1.0, 2.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]);
        assert_eq!(map.valid_mask()[3], 0.0);
    }

    /// The walk over a list of ticks: the slot each tick took.
    struct ListWalk<'a> {
        ticks: &'a [u64],
        next: usize,
        taken: Option<usize>,
        tick_of_slot: Vec<Option<usize>>,
        frames_done: usize,
    }

    impl EpisodeWalk for ListWalk<'_> {
        type Error = std::convert::Infallible;
        fn next_tick_ns(&mut self) -> Result<Option<u64>, Self::Error> {
            Ok(self.ticks.get(self.next).copied())
        }
        fn take_tick(&mut self) -> Result<(), Self::Error> {
            self.taken = Some(self.next);
            self.next += 1;
            Ok(())
        }
        fn slot(&mut self, slot: usize, filled: bool) -> Result<(), Self::Error> {
            assert_eq!(slot, self.tick_of_slot.len());
            assert_eq!(filled, self.taken.is_some());
            self.tick_of_slot.push(self.taken.take());
            Ok(())
        }
        fn frame(&mut self, frame: usize) -> Result<(), Self::Error> {
            assert_eq!(frame, self.frames_done);
            self.frames_done += 1;
            Ok(())
        }
    }

    proptest! {
        /// Whatever the jitter, gaps, clock offset and episode edges: every tick inside the
        /// span is in exactly one valid slot, in order, and the windows are whole frames.
        #[test]
        fn every_tick_of_an_episode_is_in_one_window_slot_in_order(
            offset_ns in 0u64..1_000_000_000_000,
            jitter in proptest::collection::vec(0u64..900_000, 1..3000),
            gaps in proptest::collection::vec(0usize..3000, 0..20),
            start_ms in 0u64..50,
            len_ms in 1u64..3000,
            fps in prop::sample::select(vec![1u32, 10, 25, 50, 100, 125, 200, 500, 1000]),
        ) {
            let w = (1000 / fps) as usize;
            let ticks: Vec<u64> = jitter
                .iter()
                .enumerate()
                .filter(|(i, _)| !gaps.contains(i))
                .map(|(i, j)| offset_ns + i as u64 * MS + j)
                .collect();
            let span = EpisodeSpan {
                start_ns: offset_ns + start_ms * MS,
                end_ns: offset_ns + (start_ms + len_ms) * MS,
            };
            let map = SlotMap::assign(&ticks, span, w);
            prop_assert_eq!(map.slots % w, 0);
            prop_assert!(map.frames(w) >= span.frames(w));
            let placed: Vec<usize> = map.tick_of_slot.iter().flatten().copied().collect();
            let inside: Vec<usize> = (0..ticks.len())
                .filter(|&i| ticks[i] >= span.start_ns && ticks[i] < span.end_ns)
                .collect();
            prop_assert_eq!(placed, inside);
            let window = map.window(|i| [i as f32]);
            let mask = map.valid_mask();
            let real: Vec<f32> = window
                .iter()
                .zip(&mask)
                .filter(|(_, m)| **m == 1.0)
                .map(|(v, _)| *v)
                .collect();
            let expected: Vec<f32> = (0..ticks.len())
                .filter(|&i| ticks[i] >= span.start_ns && ticks[i] < span.end_ns)
                .map(|i| i as f32)
                .collect();
            prop_assert_eq!(real, expected);

            // The walk, tick by tick, places every tick where the whole-list rule does.
            let first = ticks.partition_point(|&t| t < span.start_ns);
            let mut walk = ListWalk {
                ticks: &ticks[first..],
                next: 0,
                taken: None,
                tick_of_slot: Vec::new(),
                frames_done: 0,
            };
            let Ok(frames) = walk_episode(span, w, &mut walk);
            prop_assert_eq!(frames, map.frames(w));
            let walked: Vec<Option<usize>> =
                walk.tick_of_slot.iter().map(|t| t.map(|i| i + first)).collect();
            prop_assert_eq!(walked, map.tick_of_slot);
        }
    }
}
