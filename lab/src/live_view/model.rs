//! The view's picture of the session, from the commands and states it overhears: pure, with
//! time passed in, so the live view and the replay of a recording compute the same thing.
//!
//! What the state message does not carry is derived or left out:
//!
//! - **Force**: the master renders eq. 10 from the state's error; the view draws
//!   `K_f · position_error`, clamped to the peak force, while the slave is engaged
//!   ([`teleop_record::foxglove::ArmPicture`], the drawing the programs' recordings use). It leaves
//!   out what the master adds on top (ramp-in, fade, damping, the motion made during the round
//!   trip), so it is the spring part of the force, not the force written to the stylus. The
//!   master's own recording holds the force written (`/teleop/force`).
//! - **Passivity energy**: each message carries its port's energy sums (protocol version 4,
//!   the two-port bookkeeping): the view plots the master's from the latest command, the
//!   slave's from the latest state, and the channel's as the sum of their nets. The two
//!   reports are of different instants (each a one-way delay old), so on a long link that
//!   sum is an estimate; the one-port observer's own energy stays in the master's recording
//!   (`observed_energy_j` of `/teleop/force`).
//! - **Round trip and ages** are measured from where the view is. The round trip is the time
//!   from the view's receipt of a command to its receipt of the state echoing it. The
//!   master's clock is estimated from the smallest recent `receipt − sent` of commands (`m`),
//!   and the slave's as the master does it (NTP-style, quickest recent exchange,
//!   [`ClockOffset`]) with the command's send time on the view's clock, `sent + m`, as `t1`.
//!   Not its receipt: the view's receipt of a command is late by a varying amount (its own
//!   scheduling, a loaded machine), and the quickest-exchange filter picks exactly the
//!   exchanges where the view heard the command latest relative to the slave, which biases
//!   the offset by that lateness and makes the ages negative. And the estimate is kept within
//!   what causality allows: no command reaches the slave before it was sent (`θ ≤
//!   slave_recv − t1`) and no state reaches the view before it was sent (`θ ≥ slave_sent −
//!   receipt`), the tightest of each over the recent exchanges. The quickest exchange's
//!   midpoint assumes both ways take as long; where they do not (the slave stamps at its
//!   control tick, a loaded machine delays one side) it is off by half the difference, more
//!   than a loopback state's age, and the ages came out negative. On the operator's machine
//!   (next to the master) these are the master's own figures; elsewhere they lack the
//!   master-to-view delay.

use std::collections::VecDeque;

use teleop_kinematics::baxter::{BaxterLengths, Side};
use teleop_protocol::stats::clock_offset::ClockOffset;
use teleop_protocol::stats::Exchange;
use teleop_protocol::{Command, FaultCode, SessionTag, SlaveMode, State};
use teleop_record::foxglove::wkt::LogLevel;
use teleop_record::foxglove::{ArmPicture, ArmPose, ArmSample, ForceDrawing};

/// What the view needs to know about the session it shows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewSettings {
    /// Which arm.
    pub side: Side,
    /// The DH lengths of the slave's model (the slave's default is the URDF's).
    pub lengths: BaxterLengths,
    /// `K_f` of the force drawn, N/m (the master's default).
    pub k_f_n_per_m: f64,
    /// Peak of the force drawn, N (the master's default).
    pub max_force_n: f64,
}

impl Default for ViewSettings {
    fn default() -> Self {
        let f = teleop_master::control::ForceConfig::default();
        Self {
            side: Side::Left,
            lengths: BaxterLengths::Urdf,
            k_f_n_per_m: f.k_f_n_per_m,
            max_force_n: f.max_force_n,
        }
    }
}

/// A message and when the view received it (its own clock), ns.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Received<T> {
    /// Receipt time, ns.
    pub recv_ns: u64,
    /// The message.
    pub value: T,
}

/// A line for the view's log.
#[derive(Debug, Clone, PartialEq)]
pub struct LogEvent {
    /// When, view clock, ns.
    pub t_ns: u64,
    /// How serious.
    pub level: LogLevel,
    /// What happened.
    pub message: String,
}

/// The plotted figures of one update.
#[derive(Debug, Clone, PartialEq)]
pub struct Metrics {
    /// Sequence number of the state shown.
    pub state_seq: u64,
    /// The slave's reported tracking error (norm), m.
    pub tracking_error_m: f64,
    /// Its components, slave base frame, m.
    pub position_error_m: [f64; 3],
    /// Round trip seen from the view, ms (`None` until a state echoes a command seen).
    pub rtt_ms: Option<f64>,
    /// Age of the command the slave acted on when it sent this state, ms.
    pub command_age_ms: Option<f64>,
    /// Age of this state when the view received it, ms.
    pub state_age_ms: Option<f64>,
    /// Norm of the force drawn, N.
    pub force_n: f64,
    /// The slave's mode: `disabled`, `holding`, `engaged` or `fault`.
    pub mode: &'static str,
    /// The mode as a number to plot: 0 disabled, 1 holding, 2 engaged, 3 fault.
    pub mode_index: u8,
    /// The fault (`None` when there is none).
    pub fault: String,
    /// Whether a master holds the session.
    pub session_held: bool,
    /// The master port's energy sums from the latest command, J: into the channel, out of it.
    pub master_energy_j: [f64; 2],
    /// The slave port's energy sums from this state, J: into the channel, out of it.
    pub slave_energy_j: [f64; 2],
    /// Both ports' net input, J: the energy stored in the channel as the latest reports
    /// tell it (below zero: the channel gave out more than it took in).
    pub channel_energy_j: f64,
}

/// Everything one update of the view shows.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewUpdate {
    /// When the state shown was received, view clock, ns.
    pub t_ns: u64,
    /// The state's joint angles, rad.
    pub q_rad: [f64; 7],
    /// The arm at `q_rad`: its frames, the reported end effector, the commanded pose and the
    /// force drawn (always: the view knows `K_f`).
    pub pose: ArmPose,
    /// The plotted figures.
    pub metrics: Metrics,
}

/// A windowed minimum (current and previous window), like [`ClockOffset`]'s filter.
#[derive(Debug, Clone, Copy)]
struct WindowMin {
    current: i64,
    previous: i64,
    n: u64,
}

impl WindowMin {
    const WINDOW: u64 = 1024;

    fn new() -> Self {
        Self {
            current: i64::MAX,
            previous: i64::MAX,
            n: 0,
        }
    }

    fn observe(&mut self, v: i64) {
        if self.n > 0 && self.n.is_multiple_of(Self::WINDOW) {
            self.previous = self.current;
            self.current = i64::MAX;
        }
        self.n += 1;
        self.current = self.current.min(v);
    }

    fn get(&self) -> Option<i64> {
        let m = self.current.min(self.previous);
        (m != i64::MAX).then_some(m)
    }
}

/// Commands remembered to match the states' echoes: four seconds at 1 kHz.
const COMMANDS_REMEMBERED: usize = 4096;

fn mode_name(m: SlaveMode) -> (&'static str, u8) {
    match m {
        SlaveMode::Disabled => ("disabled", 0),
        SlaveMode::Holding => ("holding", 1),
        SlaveMode::Engaged => ("engaged", 2),
        SlaveMode::Fault => ("fault", 3),
    }
}

/// The view's model of the session.
#[derive(Debug)]
pub struct ViewModel {
    settings: ViewSettings,
    picture: ArmPicture,
    state: Option<Received<State>>,
    command: Option<Received<Command>>,
    command_times: VecDeque<(u64, u64)>,
    slave_clock: ClockOffset,
    /// Upper bound of the slave clock's offset: no command reaches the slave before it was
    /// sent, so `θ ≤ slave_recv − t1` (windowed minimum).
    slave_clock_upper: WindowMin,
    /// Lower bound: no state reaches the view before it was sent, so `θ ≥ slave_sent −
    /// recv` (windowed minimum of the negation).
    slave_clock_lower: WindowMin,
    master_clock: WindowMin,
    rtt_ns: Option<u64>,
    last_mode: Option<(SlaveMode, FaultCode)>,
    last_session: Option<SessionTag>,
    logs: Vec<LogEvent>,
    shown_seq: Option<u64>,
    states_seen: u64,
    commands_seen: u64,
}

impl ViewModel {
    /// An empty model.
    pub fn new(settings: ViewSettings) -> Self {
        Self {
            settings,
            picture: ArmPicture::new(
                settings.side,
                settings.lengths,
                Some(ForceDrawing {
                    k_f_n_per_m: settings.k_f_n_per_m,
                    max_force_n: settings.max_force_n,
                }),
            ),
            state: None,
            command: None,
            command_times: VecDeque::with_capacity(COMMANDS_REMEMBERED),
            slave_clock: ClockOffset::default(),
            slave_clock_upper: WindowMin::new(),
            slave_clock_lower: WindowMin::new(),
            master_clock: WindowMin::new(),
            rtt_ns: None,
            last_mode: None,
            last_session: None,
            logs: Vec::new(),
            shown_seq: None,
            states_seen: 0,
            commands_seen: 0,
        }
    }

    /// The settings.
    pub fn settings(&self) -> &ViewSettings {
        &self.settings
    }

    /// The arm drawn.
    pub fn picture(&self) -> &ArmPicture {
        &self.picture
    }

    /// States and commands seen so far.
    pub fn seen(&self) -> (u64, u64) {
        (self.states_seen, self.commands_seen)
    }

    /// A command the view received at `recv_ns`.
    pub fn on_command(&mut self, recv_ns: u64, c: &Command) {
        self.commands_seen += 1;
        if self.command_times.len() == COMMANDS_REMEMBERED {
            self.command_times.pop_front();
        }
        self.command_times.push_back((c.seq, recv_ns));
        self.master_clock.observe(recv_ns as i64 - c.sent_ns as i64);
        self.command = Some(Received { recv_ns, value: *c });
    }

    /// A state the view received at `recv_ns`.
    pub fn on_state(&mut self, recv_ns: u64, s: &State) {
        self.states_seen += 1;
        if let Some(&(_, cmd_recv_ns)) = self
            .command_times
            .iter()
            .rev()
            .find(|(seq, _)| *seq == s.echo_seq && s.echo_seq != 0)
        {
            // The command's send time on the view's clock (see the module's documentation).
            let sent_ns = self
                .master_clock
                .get()
                .map_or(cmd_recv_ns, |m| (s.echo_sent_ns as i64 + m).max(0) as u64);
            let ex = Exchange {
                sent_ns,
                peer_recv_ns: s.slave_recv_ns,
                peer_sent_ns: s.slave_sent_ns,
                recv_ns,
            };
            self.slave_clock_upper
                .observe(s.slave_recv_ns as i64 - sent_ns as i64);
            if self.slave_clock.observe(&ex) {
                self.rtt_ns = recv_ns.checked_sub(cmd_recv_ns);
            }
        }
        if s.slave_sent_ns != 0 {
            self.slave_clock_lower
                .observe(recv_ns as i64 - s.slave_sent_ns as i64);
        }
        if self.last_session != Some(s.session_tag) {
            let message = if s.session_tag == SessionTag::NONE {
                "no master holds the arm".to_owned()
            } else {
                format!(
                    "a master holds the arm (session tag {:016x})",
                    s.session_tag.0
                )
            };
            self.logs.push(LogEvent {
                t_ns: recv_ns,
                level: LogLevel::Info,
                message,
            });
            self.last_session = Some(s.session_tag);
        }
        if self.last_mode != Some((s.mode, s.fault)) {
            let (name, _) = mode_name(s.mode);
            let (level, message) = if s.mode == SlaveMode::Fault {
                (LogLevel::Error, format!("slave in fault: {:?}", s.fault))
            } else if self.last_mode.is_some_and(|(m, _)| m == SlaveMode::Fault) {
                (LogLevel::Warning, format!("fault cleared; slave {name}"))
            } else {
                (LogLevel::Info, format!("slave {name}"))
            };
            self.logs.push(LogEvent {
                t_ns: recv_ns,
                level,
                message,
            });
            self.last_mode = Some((s.mode, s.fault));
        }
        self.state = Some(Received { recv_ns, value: *s });
    }

    /// The log lines since the last call.
    pub fn take_logs(&mut self) -> Vec<LogEvent> {
        std::mem::take(&mut self.logs)
    }

    /// The latest state, when it was not shown yet.
    pub fn update(&mut self) -> Option<ViewUpdate> {
        let st = self.state?;
        if self.shown_seq == Some(st.value.seq) && self.shown_seq.is_some() {
            return None;
        }
        self.shown_seq = Some(st.value.seq);
        Some(self.view_of(&st))
    }

    /// The slave clock minus the view's, ns: the quickest exchange's estimate, kept within
    /// what causality allows (see the module's documentation).
    fn slave_offset_ns(&self) -> Option<i64> {
        let estimate = self.slave_clock.offset_ns()?;
        let upper = self.slave_clock_upper.get();
        let lower = self.slave_clock_lower.get().map(|v| -v);
        Some(match (lower, upper) {
            (Some(lo), Some(hi)) if lo <= hi => estimate.clamp(lo, hi),
            // Bounds that contradict each other: the states' wins, so that no state is
            // younger than zero (seen in a demo on an overloaded machine, about its
            // engagement: a command the slave stamped received 20 ms before the states'
            // bound allows).
            (Some(lo), Some(_)) => estimate.max(lo),
            (Some(lo), None) => estimate.max(lo),
            (None, Some(hi)) => estimate.min(hi),
            (None, None) => estimate,
        })
    }

    fn view_of(&self, st: &Received<State>) -> ViewUpdate {
        let s = &st.value;
        let sample = ArmSample::from(s);
        let pose = self.picture.pose(&sample);
        let force_n = pose.force_n.unwrap_or_default();
        let theta = self.slave_offset_ns();
        let master = self.master_clock.get();
        let ms = |ns: i64| ns as f64 * 1e-6;
        let command_age_ms = match (theta, master) {
            (Some(th), Some(m)) if s.echo_seq != 0 => Some(ms(
                (s.slave_sent_ns as i64 - th) - (s.echo_sent_ns as i64 + m)
            )),
            _ => None,
        };
        let state_age_ms = theta.map(|th| ms(st.recv_ns as i64 - (s.slave_sent_ns as i64 - th)));
        let (mode, mode_index) = mode_name(s.mode);
        let sums = |e: &teleop_protocol::EnergyReport| [e.input_j(), e.output_j()];
        let master_energy_j = self.command.map_or([0.0; 2], |c| sums(&c.value.energy));
        let slave_energy_j = sums(&s.energy);
        let net = |e: [f64; 2]| e[0] - e[1];
        ViewUpdate {
            t_ns: st.recv_ns,
            q_rad: sample.q_rad,
            pose,
            metrics: Metrics {
                state_seq: s.seq,
                tracking_error_m: f64::from(s.tracking_error_m),
                position_error_m: sample.position_error_m,
                rtt_ms: self.rtt_ns.map(|n| n as f64 * 1e-6),
                command_age_ms,
                state_age_ms,
                force_n: force_n.norm(),
                mode,
                mode_index,
                fault: format!("{:?}", s.fault),
                session_held: s.session_tag != SessionTag::NONE,
                master_energy_j,
                slave_energy_j,
                channel_energy_j: net(master_energy_j) + net(slave_energy_j),
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;
    use teleop_protocol::Pose;

    fn command(seq: u64, sent_ns: u64) -> Command {
        Command {
            seq,
            sent_ns,
            ..Command::default()
        }
    }

    fn state(seq: u64, echo: &Command, slave_recv_ns: u64, slave_sent_ns: u64) -> State {
        let mut s = State {
            seq,
            echo_seq: echo.seq,
            echo_sent_ns: echo.sent_ns,
            slave_recv_ns,
            slave_sent_ns,
            mode: SlaveMode::Engaged,
            session_tag: SessionTag(7),
            ee_pose: Pose {
                position_m: [0.6, 0.2, 0.1],
                orientation_wxyz: [1.0, 0.0, 0.0, 0.0],
            },
            ..State::default()
        };
        s.set_position_error_m([0.01, 0.0, -0.02]);
        s
    }

    #[test]
    fn ages_and_round_trip_come_out_of_the_echoes() {
        // Master clock = view clock + 1 s, slave clock = view clock + 5 s; 2 ms each way,
        // the slave holds a command 1 ms; the view receives commands 0.1 ms after they are sent.
        let mut m = ViewModel::new(ViewSettings::default());
        for i in 1..50u64 {
            let sent_view = i * 10_000_000;
            let c = command(i, sent_view + 1_000_000_000);
            m.on_command(sent_view + 100_000, &c);
            let slave_recv = sent_view + 2_000_000 + 5_000_000_000;
            let s = state(i, &c, slave_recv, slave_recv + 1_000_000);
            m.on_state(sent_view + 5_000_000, &s);
        }
        let u = m.update().expect("a state to show");
        let rtt = u.metrics.rtt_ms.unwrap();
        assert!((rtt - 4.9).abs() < 1e-6, "{rtt}");
        // θ is off by half the asymmetry of the view's exchange (1.9 ms forward, 2 ms back).
        let age = u.metrics.command_age_ms.unwrap();
        assert!((age - 3.0).abs() < 0.2, "{age}");
        let state_age = u.metrics.state_age_ms.unwrap();
        assert!((state_age - 2.0).abs() < 0.2, "{state_age}");
        assert!(m.update().is_none(), "a state is shown once");
    }

    #[test]
    fn a_view_that_hears_some_commands_late_still_gets_positive_ages() {
        // Every clock the same; 2 ms master → slave, 0.5 or 1 ms slave → view (alternating),
        // the slave holds a command 0.2 ms; the view hears most commands 0.1 ms after they
        // are sent, every seventh 2.9 ms after (it was busy). Paired on the view's receipt, a
        // late one with the slow way back is the quickest exchange (0.1 ms of network round
        // trip), the offset comes out 0.95 ms off and a state on the quick way back is
        // −0.45 ms old.
        let mut m = ViewModel::new(ViewSettings::default());
        let mut ages = Vec::new();
        for i in 1..200u64 {
            let sent = i * 1_000_000;
            let c = command(i, sent);
            let late = if i % 7 == 0 { 2_900_000 } else { 100_000 };
            m.on_command(sent + late, &c);
            let slave_recv = sent + 2_000_000;
            let back = if i % 2 == 0 { 500_000 } else { 1_000_000 };
            let s = state(i, &c, slave_recv, slave_recv + 200_000);
            m.on_state(slave_recv + 200_000 + back, &s);
            if let Some(u) = m.update() {
                let true_ms = back as f64 * 1e-6;
                ages.extend(u.metrics.state_age_ms.map(|a| (a, true_ms)));
            }
        }
        assert!(ages.len() > 100);
        for (a, true_ms) in &ages {
            // Never below the true age; above it by half the asymmetry of the quickest
            // exchange (1.9 ms forward as the view sees it, 0.5 ms back): 0.7 ms.
            assert!(
                *a >= true_ms - 1e-9 && *a <= true_ms + 0.7 + 1e-9,
                "state age {a} ms, truly {true_ms} ms"
            );
        }
    }

    #[test]
    fn asymmetric_ways_give_no_state_an_age_below_zero() {
        // Every clock the same; the view hears each command as it is sent. Even commands take
        // 0.5 ms to the slave and their states 1.5 ms back; odd ones 4 ms and 0.2 ms. The
        // quickest exchange (an even one, 2 ms) puts the slave's clock 0.5 ms behind, and
        // the odd states come out −0.3 ms old; causality (no state arrives before it left)
        // keeps the offset at −0.2 ms or later.
        let mut m = ViewModel::new(ViewSettings::default());
        let mut ages = Vec::new();
        for i in 1..300u64 {
            let sent = i * 10_000_000;
            let c = command(i, sent);
            m.on_command(sent, &c);
            let (fwd, back) = if i % 2 == 0 {
                (500_000, 1_500_000)
            } else {
                (4_000_000, 200_000)
            };
            let s = state(i, &c, sent + fwd, sent + fwd + 100_000);
            m.on_state(sent + fwd + 100_000 + back, &s);
            // After the first exchange of each kind (the first alone puts the offset at its
            // own midpoint, 1.9 ms ahead).
            if let Some(u) = m.update().filter(|_| i > 2) {
                ages.extend(u.metrics.state_age_ms.map(|a| (a, back as f64 * 1e-6)));
            }
        }
        assert!(ages.len() > 200);
        for (a, true_ms) in &ages {
            assert!(
                *a >= -1e-9 && *a <= true_ms + 1e-9,
                "state age {a} ms, truly {true_ms} ms"
            );
        }
    }

    #[test]
    fn the_force_is_the_clamped_spring_of_the_error_while_engaged() {
        let mut m = ViewModel::new(ViewSettings::default());
        let c = command(1, 0);
        let mut s = state(1, &c, 0, 0);
        m.on_state(1, &s);
        let u = m.update().unwrap();
        let expected = Vector3::new(0.01, 0.0, -0.02) * 50.0;
        assert!((u.pose.force_n.unwrap() - expected).norm() < 1e-5);
        assert!((u.pose.target.translation.vector - Vector3::new(0.59, 0.2, 0.12)).norm() < 1e-6);
        s.seq = 2;
        s.set_position_error_m([1.0, 0.0, 0.0]);
        m.on_state(2, &s);
        assert!((m.update().unwrap().metrics.force_n - 3.3).abs() < 1e-9);
        s.seq = 3;
        s.mode = SlaveMode::Holding;
        m.on_state(3, &s);
        assert_eq!(m.update().unwrap().pose.force_n, Some(Vector3::zeros()));
    }

    #[test]
    fn mode_changes_and_faults_are_logged_once() {
        let mut m = ViewModel::new(ViewSettings::default());
        let c = command(1, 0);
        let mut s = state(1, &c, 0, 0);
        m.on_state(1, &s);
        m.on_state(2, &s);
        s.mode = SlaveMode::Fault;
        s.fault = FaultCode::ALL[1];
        m.on_state(3, &s);
        s.mode = SlaveMode::Disabled;
        s.fault = FaultCode::None;
        m.on_state(4, &s);
        let logs = m.take_logs();
        let text: Vec<&str> = logs.iter().map(|l| l.message.as_str()).collect();
        assert_eq!(logs.len(), 4, "{text:?}");
        assert!(text[0].contains("holds the arm"));
        assert_eq!(text[1], "slave engaged");
        assert_eq!(logs[2].level, LogLevel::Error);
        assert!(text[2].starts_with("slave in fault: "), "{text:?}");
        assert_eq!(logs[3].level, LogLevel::Warning);
        assert!(m.take_logs().is_empty());
    }

    #[test]
    fn the_channel_energy_is_both_reports_nets() {
        let mut m = ViewModel::new(ViewSettings::default());
        let mut c = command(1, 0);
        c.energy = teleop_protocol::EnergyReport {
            input_j: 0.5,
            output_j: 0.125,
            granted_j: 0.0,
        };
        m.on_command(10, &c);
        let mut s = state(1, &c, 0, 0);
        s.energy = teleop_protocol::EnergyReport {
            input_j: 0.25,
            output_j: 0.5,
            granted_j: 0.0,
        };
        m.on_state(20, &s);
        let u = m.update().unwrap();
        assert_eq!(u.metrics.master_energy_j, [0.5, 0.125]);
        assert_eq!(u.metrics.slave_energy_j, [0.25, 0.5]);
        // (0.5 − 0.125) + (0.25 − 0.5): the channel holds 0.125 J.
        assert_eq!(u.metrics.channel_energy_j, 0.125);
    }
}
