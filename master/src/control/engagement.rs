//! The master's engagement machine: `Disengaged → Engaged ⇄ Clutched`, back to `Disengaged`.
//!
//! Laid out as the slave's mode machine (`teleop_slave::control::mode`) is, and as dVRK's
//! teleoperation reads: per mode an *enter* function (what changes on the way in: the anchor
//! and a new engage epoch, or the re-arm after a release), a *transition* function (the rules
//! that leave it, checked every tick), and a *run* function (the target the mode sends). The
//! rules every mode shares — the deadman seen released re-arms, a press is an edge — come
//! first, in [`Controller::update_engagement`]. Why the shape: both sides of the link then
//! read the same way, and a rule is found in the mode it leaves.
//!
//! Button 1 is the deadman: pressing it (after a release, with the link ready and the device
//! calibrated) engages with a new engage epoch; releasing it disengages at once. Button 2 is
//! the clutch: while held the target is frozen (the slave holds); on release the offset
//! between stylus and target is re-captured and a new epoch tells the slave to re-capture
//! too, so the target continues from where it stopped.

use nalgebra::{Isometry3, Translation3};

use super::{ControlEvent, ControlEvents, ControlInput, Controller, Mapped};

/// Where the master is in its engagement cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Engagement {
    /// Not driving the slave: zero force, commands say "operator absent".
    #[default]
    Disengaged,
    /// Driving the slave and rendering force.
    Engaged,
    /// Deadman held, clutch held: slave holds, force fades, target frozen.
    Clutched,
}

impl Engagement {
    /// Short name for status lines.
    pub fn as_str(self) -> &'static str {
        match self {
            Engagement::Disengaged => "disengaged",
            Engagement::Engaged => "engaged",
            Engagement::Clutched => "clutched",
        }
    }
}

/// What one tick's transitions read: the buttons, and whether the master may drive.
#[derive(Debug, Clone, Copy)]
struct Inputs<'a> {
    /// Deadman held.
    deadman: bool,
    /// Clutch held.
    clutch: bool,
    /// The deadman went down this tick.
    pressed_now: bool,
    /// The link is ready (handshake done, the slave alive).
    peer_ready: bool,
    /// A trustworthy, calibrated sample and a ready link.
    can_drive: bool,
    /// The sample, mapped (`None`: not trustworthy).
    mapped: Option<&'a Mapped>,
}

impl Controller {
    /// The rules every mode shares, then the current mode's transition.
    pub(super) fn update_engagement(
        &mut self,
        input: &ControlInput,
        mapped: Option<&Mapped>,
        events: &mut ControlEvents,
    ) {
        let b = input.sample.buttons;
        // A new session of the network side (a switch to another arm, a handshake after a
        // loss): whatever the deadman did before belongs to another session, so a press held
        // across it is not a press (the slave asks the same, PROTOCOL.md 6.3), and an
        // engagement of the old one (should this tick be the first to see the change) ends.
        let new_session = input.peer_session != self.peer_session;
        if new_session {
            self.peer_session = input.peer_session;
            self.armed = false;
        }
        if !b.button1 {
            self.armed = true;
        }
        self.watch_next_target_gesture(input, events);
        let inputs = Inputs {
            deadman: b.button1,
            clutch: b.button2,
            pressed_now: b.button1 && !self.last_buttons.button1,
            peer_ready: input.peer_ready && !new_session,
            can_drive: mapped.is_some()
                && input.sample.calibrated
                && input.peer_ready
                && !new_session,
            mapped,
        };
        self.last_buttons = b;
        match self.engagement {
            Engagement::Disengaged => self.disengaged_transitions(&inputs, events),
            Engagement::Engaged => self.engaged_transitions(&inputs, events),
            Engagement::Clutched => self.clutched_transitions(&inputs, events),
        }
    }

    /// The clutch held alone, while disengaged, for [`crate::pairing::CYCLE_HOLD_S`] asks
    /// once per hold for the next target ([`ControlEvent::NextTarget`]); the deadman pressed
    /// meanwhile cancels it.
    fn watch_next_target_gesture(&mut self, input: &ControlInput, events: &mut ControlEvents) {
        let b = input.sample.buttons;
        if !(b.button2 && !b.button1 && self.engagement == Engagement::Disengaged) {
            self.clutch_alone_since_ns = None;
            self.cycle_asked = false;
            return;
        }
        let since = *self.clutch_alone_since_ns.get_or_insert(input.now_ns);
        let hold_ns = (crate::pairing::CYCLE_HOLD_S * 1e9) as u64;
        if !self.cycle_asked && input.now_ns.saturating_sub(since) >= hold_ns {
            self.cycle_asked = true;
            events.insert(ControlEvent::NextTarget);
        }
    }

    /// The current mode's target: the stylus while engaged, frozen otherwise.
    pub(super) fn run_engagement(&mut self, mapped: Option<&Mapped>) {
        match self.engagement {
            Engagement::Engaged => self.run_engaged(mapped),
            Engagement::Disengaged | Engagement::Clutched => self.run_frozen(mapped),
        }
    }

    // Disengaged.

    /// Leaves `Disengaged` on a press that may engage; says why a press may not.
    fn disengaged_transitions(&mut self, i: &Inputs<'_>, events: &mut ControlEvents) {
        if i.deadman && i.can_drive && self.armed {
            if let Some(m) = i.mapped {
                self.enter_engaged(m);
                events.insert(ControlEvent::Engaged);
            }
        } else if i.pressed_now {
            if !i.peer_ready {
                events.insert(ControlEvent::PeerNotReady);
            } else if !self.armed {
                events.insert(ControlEvent::PressAgain);
            }
        } else if i.deadman && !self.armed && i.can_drive {
            // Held since before the master could engage: ask for a fresh press.
            events.insert(ControlEvent::PressAgain);
        }
    }

    /// Into `Disengaged` from `Engaged` or `Clutched`: the deadman released, or the link or
    /// the device lost (then a new press is needed, and a link lost under a held deadman
    /// fades the force out instead of stopping it).
    fn enter_disengaged(&mut self, i: &Inputs<'_>, events: &mut ControlEvents) {
        self.link_fade = i.deadman && !i.peer_ready;
        self.engagement = Engagement::Disengaged;
        self.armed = !i.deadman;
        events.insert(ControlEvent::Disengaged);
    }

    /// `Disengaged` and `Clutched` send the target where it stopped (the stylus's mapped pose
    /// before anything was ever sent).
    fn run_frozen(&mut self, mapped: Option<&Mapped>) {
        if self.target.is_none() {
            self.target = mapped.map(|m| m.mapped_slave);
        }
    }

    // Engaged.

    /// Into `Engaged` (a press, or the clutch's release): re-captures the offset so the
    /// target continues from where it is, takes a pending motion scale, and starts a new
    /// epoch.
    fn enter_engaged(&mut self, m: &Mapped) {
        if let Some(scale) = self.pending_scale.take() {
            self.motion_scale = scale;
        }
        self.anchor_target = self.target.unwrap_or(m.mapped_slave);
        self.anchor_mapped = m.mapped_slave;
        self.epoch = self.epoch.wrapping_add(1);
        self.epoch_first_seq = self.seq + 1;
        self.engagement = Engagement::Engaged;
        self.renderer.reset_gain();
    }

    /// Leaves `Engaged` when the deadman is released or driving is lost, or for `Clutched`.
    fn engaged_transitions(&mut self, i: &Inputs<'_>, events: &mut ControlEvents) {
        if !i.deadman || !i.can_drive {
            self.enter_disengaged(i, events);
        } else if i.clutch {
            self.enter_clutched(events);
        }
    }

    /// `Engaged` sends the stylus, indexed from the anchor.
    fn run_engaged(&mut self, mapped: Option<&Mapped>) {
        if let Some(m) = mapped {
            self.target = Some(self.indexed_target(&m.mapped_slave));
        } else {
            self.run_frozen(mapped);
        }
    }

    /// Target = anchor + scale · (mapped − mapped at anchor); rotation composed the same way
    /// the slave composes it (`anchor ∘ mapped_anchor⁻¹ ∘ mapped`).
    fn indexed_target(&self, mapped: &Isometry3<f64>) -> Isometry3<f64> {
        let dp = mapped.translation.vector - self.anchor_mapped.translation.vector;
        let p = self.anchor_target.translation.vector + dp * self.motion_scale;
        let r =
            self.anchor_target.rotation * self.anchor_mapped.rotation.inverse() * mapped.rotation;
        Isometry3::from_parts(Translation3::from(p), r)
    }

    // Clutched.

    /// Into `Clutched`: the target stays where it is (the slave holds, the force fades).
    fn enter_clutched(&mut self, events: &mut ControlEvents) {
        self.engagement = Engagement::Clutched;
        events.insert(ControlEvent::ClutchPressed);
    }

    /// Leaves `Clutched` when the deadman is released or driving is lost, or back to
    /// `Engaged` on the clutch's release (re-indexed, a new epoch).
    fn clutched_transitions(&mut self, i: &Inputs<'_>, events: &mut ControlEvents) {
        if !i.deadman || !i.can_drive {
            self.enter_disengaged(i, events);
        } else if !i.clutch {
            if let Some(m) = i.mapped {
                self.enter_engaged(m);
            }
            events.insert(ControlEvent::ClutchReleased);
        }
    }
}
