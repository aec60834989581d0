//! A recording played into the live view: its commands and states go through the same model
//! and publisher as a live session's, at the recording's own pace (or faster), so a recorded
//! session is watched in Foxglove with the same layout, whatever program recorded it.
//!
//! The recorded forms leave out what the view does not draw; what they lack is filled in
//! plainly: a state's session tag (not recorded) counts as held unless the slave was
//! disabled, and its fault code as none (the mode still says `fault`). The energy sums of
//! commands and states and the commands' coupling stiffness are recorded (protocol version 3)
//! and played as recorded; a recording made before they were reads them as zero.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use teleop_protocol::{
    Buttons, Command, ControlMode, EnergyReport, FaultCode, Pose, SessionTag, SlaveMode, State,
};
use teleop_record::messages::{CommandRecord, StateRecordOwned, TOPIC_COMMAND, TOPIC_STATE};
use teleop_record::Recording;

use super::{Publisher, ViewSink};

/// One message of the recording, at its log time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Recorded {
    /// A command (master → slave).
    Command(Command),
    /// A state (slave → master).
    State(State),
}

/// The recording's commands and states in log-time order, ns.
pub fn timeline(rec: &Recording) -> anyhow::Result<Vec<(u64, Recorded)>> {
    let commands: Vec<(u64, CommandRecord)> = rec.topic(TOPIC_COMMAND)?;
    let states: Vec<(u64, StateRecordOwned)> = rec.topic(TOPIC_STATE)?;
    anyhow::ensure!(
        !states.is_empty(),
        "the recording has no states on {TOPIC_STATE}: nothing to show"
    );
    let mut out: Vec<(u64, Recorded)> = commands
        .iter()
        .map(|(t, c)| (*t, Recorded::Command(command_of(c))))
        .chain(
            states
                .iter()
                .map(|(t, s)| state_of(s).map(|s| (*t, Recorded::State(s))))
                .collect::<anyhow::Result<Vec<_>>>()?,
        )
        .collect();
    out.sort_by_key(|(t, _)| *t);
    Ok(out)
}

fn command_of(c: &CommandRecord) -> Command {
    Command {
        seq: c.seq,
        sent_ns: c.sent_ns,
        mode: if c.task_space {
            ControlMode::TaskSpace
        } else {
            ControlMode::JointSpace
        },
        pose: Pose {
            position_m: c.position_m,
            orientation_wxyz: c.orientation_wxyz,
        },
        omni_angles_rad: c.omni_angles_rad,
        buttons: Buttons {
            operator_present: c.operator_present,
            clutch: c.clutch,
        },
        engage_epoch: c.engage_epoch,
        energy: energy(c.energy_input_j, c.energy_output_j, c.energy_granted_j),
        coupling_n_per_m: c.coupling_n_per_m as f32,
        ..Command::default()
    }
}

/// The wire's sums (f32, as sent) from the recorded ones (widened from them, so exact).
fn energy(input_j: f64, output_j: f64, granted_j: f64) -> EnergyReport {
    EnergyReport {
        input_j: input_j as f32,
        output_j: output_j as f32,
        granted_j: granted_j as f32,
    }
}

fn state_of(r: &StateRecordOwned) -> anyhow::Result<State> {
    let mode = match r.mode.as_str() {
        "disabled" => SlaveMode::Disabled,
        "holding" => SlaveMode::Holding,
        "engaged" => SlaveMode::Engaged,
        "fault" => SlaveMode::Fault,
        other => anyhow::bail!("state {}: unknown mode `{other}`", r.seq),
    };
    let mut s = State {
        session_tag: if mode == SlaveMode::Disabled {
            SessionTag::NONE
        } else {
            SessionTag(1)
        },
        seq: r.seq,
        echo_seq: r.echo_seq,
        echo_sent_ns: r.echo_sent_ns,
        slave_recv_ns: r.slave_recv_ns,
        slave_sent_ns: r.slave_sent_ns,
        q_rad: r.q_rad.map(|q| q as f32),
        ee_pose: Pose {
            position_m: r.ee_position_m,
            orientation_wxyz: r.ee_orientation_wxyz,
        },
        mode,
        fault: FaultCode::None,
        energy: energy(r.energy_input_j, r.energy_output_j, r.energy_granted_j),
        ..State::default()
    };
    s.set_position_error_m(r.position_error_m);
    Ok(s)
}

/// What a replay did.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ReplayTotals {
    /// Messages fed to the model.
    pub messages: u64,
    /// Updates published.
    pub updates: u64,
    /// Recording time covered, s.
    pub recorded_s: f64,
}

/// Plays `events` through `publisher` into `sinks`, `speed` times real time (1: as
/// recorded), publishing at most `rate_hz`; stops early when `stop` is set. The model's clock
/// is the recording's log time.
pub fn play(
    events: &[(u64, Recorded)],
    publisher: &mut Publisher,
    sinks: &mut [&mut dyn ViewSink],
    speed: f64,
    rate_hz: f64,
    stop: &AtomicBool,
) -> anyhow::Result<ReplayTotals> {
    anyhow::ensure!(
        speed.is_finite() && speed > 0.0,
        "the replay speed must be positive, not {speed}"
    );
    anyhow::ensure!(
        rate_hz.is_finite() && rate_hz > 0.0,
        "the view rate must be positive, not {rate_hz}"
    );
    let mut totals = ReplayTotals::default();
    let Some(&(t0, _)) = events.first() else {
        return Ok(totals);
    };
    let period_ns = (1e9 / rate_hz) as u64;
    let started = Instant::now();
    let mut next_publish_ns = t0;
    for &(t, ref event) in events {
        if stop.load(Ordering::Acquire) {
            break;
        }
        // Publish what is due before this message, pacing on the wall clock.
        while next_publish_ns <= t {
            let due = Duration::from_secs_f64((next_publish_ns - t0) as f64 * 1e-9 / speed);
            if let Some(wait) = due.checked_sub(started.elapsed()) {
                std::thread::sleep(wait);
            }
            if publisher.publish(next_publish_ns, sinks) {
                totals.updates += 1;
            }
            next_publish_ns += period_ns;
        }
        match event {
            Recorded::Command(c) => publisher.model_mut().on_command(t, c),
            Recorded::State(s) => publisher.model_mut().on_state(t, s),
        }
        totals.messages += 1;
        totals.recorded_s = (t - t0) as f64 * 1e-9;
    }
    if publisher.publish(next_publish_ns, sinks) {
        totals.updates += 1;
    }
    Ok(totals)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::live_view::publish::CollectSink;
    use crate::live_view::{Topic, ViewModel, ViewSettings};
    use teleop_record::foxglove::World;
    use teleop_record::RecordedMessage;

    fn recording() -> Recording {
        let mut rec = Recording::default();
        for k in 0..50u64 {
            let t = 1_000_000_000 + k * 2_000_000;
            let c = Command {
                seq: k + 1,
                sent_ns: t,
                energy: EnergyReport {
                    input_j: 0.5,
                    output_j: 0.125,
                    granted_j: 0.0,
                },
                coupling_n_per_m: 80.0,
                ..Command::default()
            };
            rec.messages.push(RecordedMessage {
                topic: TOPIC_COMMAND.into(),
                log_time_ns: t,
                value: serde_json::to_value(CommandRecord::from(&c)).unwrap(),
            });
            let mut s = State {
                seq: k + 1,
                echo_seq: k + 1,
                echo_sent_ns: t,
                mode: SlaveMode::Engaged,
                energy: EnergyReport {
                    input_j: 0.25,
                    output_j: 0.5,
                    granted_j: 0.0,
                },
                ..State::default()
            };
            s.q_rad[1] = -0.5 + 0.01 * k as f32;
            rec.messages.push(RecordedMessage {
                topic: TOPIC_STATE.into(),
                log_time_ns: t + 1_000_000,
                value: serde_json::to_value(teleop_record::messages::StateRecord::from(&s))
                    .unwrap(),
            });
        }
        rec
    }

    #[test]
    fn a_recording_plays_into_the_views_channels_with_the_recorded_angles() {
        let events = timeline(&recording()).unwrap();
        assert_eq!(events.len(), 100);
        let mut publisher =
            Publisher::new(ViewModel::new(ViewSettings::default()), World::default());
        let mut sink = CollectSink::default();
        let stop = AtomicBool::new(false);
        // 0.1 s of recording at 50× real time: 2 ms of wall clock.
        let totals = play(&events, &mut publisher, &mut [&mut sink], 50.0, 60.0, &stop).unwrap();
        assert_eq!(totals.messages, 100);
        assert!((totals.recorded_s - 0.099).abs() < 1e-9, "{totals:?}");
        // 0.099 s at 60 Hz: six publishing instants, the first before any state, and the
        // last one after the end; each update carries the newest state's frames.
        assert_eq!(totals.updates, 6, "{totals:?}");
        let joints: Vec<&serde_json::Value> = sink
            .messages
            .iter()
            .filter(|(t, _, _)| *t == Topic::Joints)
            .map(|(_, _, v)| v)
            .collect();
        assert_eq!(joints.len() as u64, totals.updates);
        let last = joints.last().unwrap();
        assert_eq!(last["state_seq"], 50);
        assert!((last["q_rad"][1].as_f64().unwrap() - (-0.5 + 0.49)).abs() < 1e-6);
        assert_eq!(
            sink.messages
                .iter()
                .filter(|(t, _, v)| *t == Topic::Metrics && v["mode"] == "engaged")
                .count() as u64,
            totals.updates
        );
        // The recorded energy sums, not zeros: (0.5 − 0.125) + (0.25 − 0.5) = 0.125 J.
        let metrics = &sink
            .messages
            .iter()
            .rfind(|(t, _, _)| *t == Topic::Metrics)
            .unwrap()
            .2;
        assert_eq!(metrics["master_energy_j"], serde_json::json!([0.5, 0.125]));
        assert_eq!(metrics["slave_energy_j"], serde_json::json!([0.25, 0.5]));
        assert_eq!(metrics["channel_energy_j"], 0.125);
        let Recorded::Command(c) = events[0].1 else {
            panic!("a command first")
        };
        assert_eq!(c.coupling_n_per_m, 80.0);
    }

    #[test]
    fn a_recording_without_states_is_refused_by_name() {
        let mut rec = recording();
        rec.messages.retain(|m| m.topic != TOPIC_STATE);
        let err = timeline(&rec).unwrap_err().to_string();
        assert!(err.contains("no states on /teleop/state"), "{err}");
    }
}
