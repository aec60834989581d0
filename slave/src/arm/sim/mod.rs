//! Physics simulation of one Baxter arm with rapier3d (f64).
//!
//! The arm is a reduced-coordinate multibody built from the arm model ([`ArmModel`], in
//! [`crate::arm::model`]: what the robot is; this module holds only the physics): seven
//! links with the URDF masses and inertias, revolute joints with their limits and viscous
//! damping, and on each joint a PD position motor (implicit spring-damper, torque clamped at the joint's
//! effort limit) — the "simple PD strategy" of the paper's slave. Like Baxter's own
//! controller, the motors add gravity compensation computed from the model, so free-space
//! tracking has no steady sag. The scene ([`Scene`]) adds a floor and static boxes, so
//! pushing the end effector into a table stops it at the surface and the tracking error
//! grows.
//!
//! Targets are taken as given: the arm guard ([`crate::arm::guard::TargetGuard`]), which the
//! program puts around every backend, refuses non-finite targets and keeps the others inside
//! the joint limits before they get here; the joints' own limits stop the links.
//!
//! Time is explicit and deterministic: [`SimArm::step`] advances one fixed step `dt_s`
//! (default 1 ms), [`Arm::advance`] steps until the simulated clock reaches `now`. No wall
//! clock, no threads, no randomness.
//!
//! What the physics costs: 75 µs of an engaged 2 ms tick at 500 Hz stepped inline (two 1 ms
//! steps of the default table scene; `cargo bench -p teleop-slave --bench tick`, load 2;
//! 200 µs at load 6) against about 1 µs for everything else the tick does. So the program does not step it on its control thread:
//! it runs it on a thread of its own ([`crate::arm::threaded::ThreadedArm`]), beside the
//! control loop as a real arm's controllers are, while the lab's harness steps it inline on
//! its virtual clock for its determinism.

pub mod scene;

use nalgebra::{Isometry3, Point3, UnitQuaternion, Vector3};
use rapier3d_f64::math::{Matrix as RMatrix, Pose as RPose, Vector as RVector};
use rapier3d_f64::prelude::{
    ColliderBuilder, ColliderHandle, GenericJointBuilder, Group, InteractionGroups,
    InteractionTestMode, JointAxesMask, JointAxis, MassProperties, MotorModel,
    MultibodyJointHandle, PhysicsWorld, RigidBodyBuilder, RigidBodyHandle,
};
use teleop_kinematics::baxter::Side;

pub use scene::{Scene, SceneError, SceneObject};

use crate::arm::model::{joint_names, ArmModel, NEUTRAL_Q_RAD};
use crate::arm::{Arm, ArmError, ArmState, ArmStatus, JOINTS};

/// PD gains of the joint position motors.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PdGains {
    /// Stiffness per joint, N·m/rad.
    pub kp_nm_per_rad: [f64; JOINTS],
    /// Damping per joint, N·m·s/rad.
    pub kd_nms_per_rad: [f64; JOINTS],
}

impl Default for PdGains {
    /// Gains tuned on the URDF inertias for a critically damped-to-slightly-underdamped step
    /// response that settles (±2 %) within 0.5 s at every joint (see the `pd_step_response`
    /// test).
    fn default() -> Self {
        Self {
            kp_nm_per_rad: [1000.0, 1500.0, 600.0, 600.0, 150.0, 150.0, 60.0],
            kd_nms_per_rad: [80.0, 120.0, 30.0, 30.0, 4.0, 3.0, 1.0],
        }
    }
}

/// Settings of the physics simulator.
#[derive(Debug, Clone, PartialEq)]
pub struct SimConfig {
    /// Which arm (selects the mount and the joint names).
    pub side: Side,
    /// Fixed physics step, seconds (≤ 1 ms for a 1 kHz simulation).
    pub dt_s: f64,
    /// PD gains of the motors.
    pub gains: PdGains,
    /// Add model-based gravity compensation to the motor torques.
    pub gravity_compensation: bool,
    /// Gravity along −z of the `base` frame, m/s².
    pub gravity_m_s2: f64,
    /// Joint positions at start.
    pub initial_q_rad: [f64; JOINTS],
    /// Start with the motors enabled.
    pub start_enabled: bool,
    /// Constraint solver iterations per step.
    pub solver_iterations: usize,
    /// Most steps one [`Arm::advance`] runs; when the simulation is further behind (a slow
    /// machine, a debug build) it drops the rest of the interval and falls behind the caller's
    /// clock instead of stalling it. [`SimArm::dropped_ns`] counts what was dropped.
    pub max_catch_up_steps: u32,
    /// The world around the arm.
    pub scene: Scene,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            side: Side::Left,
            dt_s: 0.001,
            gains: PdGains::default(),
            gravity_compensation: true,
            gravity_m_s2: 9.81,
            initial_q_rad: NEUTRAL_Q_RAD,
            start_enabled: true,
            solver_iterations: 4,
            max_catch_up_steps: 50,
            scene: Scene::default(),
        }
    }
}

/// Errors building a simulation.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SimError {
    /// A setting is out of range.
    #[error("simulator setting {field} is invalid ({value})")]
    Invalid {
        /// The setting.
        field: &'static str,
        /// Its value.
        value: f64,
    },
    /// The scene is invalid.
    #[error(transparent)]
    Scene(#[from] SceneError),
    /// rapier refused a joint (a model defect: the chain is not a tree).
    #[error("the multibody rejected joint {joint}")]
    Joint {
        /// The joint's name.
        joint: String,
    },
}

const ARM_GROUP: Group = Group::GROUP_1;
const SCENE_GROUP: Group = Group::GROUP_2;

fn rv(v: &Vector3<f64>) -> RVector {
    RVector::new(v.x, v.y, v.z)
}

fn nv(v: RVector) -> Vector3<f64> {
    Vector3::new(v.x, v.y, v.z)
}

fn rpose(p: &Isometry3<f64>) -> RPose {
    RPose::from(*p)
}

fn npose(p: &RPose) -> Isometry3<f64> {
    Isometry3::from(*p)
}

/// The physics-simulated Baxter arm.
pub struct SimArm {
    world: PhysicsWorld,
    config: SimConfig,
    joint_handles: [MultibodyJointHandle; JOINTS],
    link_bodies: [RigidBodyHandle; JOINTS],
    root_body: RigidBodyHandle,
    arm_colliders: Vec<ColliderHandle>,
    tool: Isometry3<f64>,
    max_effort_nm: [f64; JOINTS],
    targets_rad: [f64; JOINTS],
    enabled: bool,
    steps: u64,
    dt_ns: u64,
    dropped_ns: u64,
    state: ArmState,
}

impl std::fmt::Debug for SimArm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimArm")
            .field("side", &self.config.side)
            .field("time_ns", &self.time_ns())
            .field("enabled", &self.enabled)
            .field("q_rad", &self.state.q_rad)
            .finish_non_exhaustive()
    }
}

impl SimArm {
    /// Builds the simulation at `config.initial_q_rad`, at rest, at simulated time 0.
    pub fn new(model: &ArmModel, config: SimConfig) -> Result<Self, SimError> {
        if !(config.dt_s.is_finite() && config.dt_s > 0.0 && config.dt_s <= 0.01) {
            return Err(SimError::Invalid {
                field: "dt_s",
                value: config.dt_s,
            });
        }
        if !(config.gravity_m_s2.is_finite() && config.gravity_m_s2 >= 0.0) {
            return Err(SimError::Invalid {
                field: "gravity_m_s2",
                value: config.gravity_m_s2,
            });
        }
        for (i, q) in config.initial_q_rad.iter().enumerate() {
            let j = &model.joints[i];
            if !(q.is_finite() && *q >= j.lower_rad && *q <= j.upper_rad) {
                return Err(SimError::Invalid {
                    field: "initial_q_rad",
                    value: *q,
                });
            }
        }
        for g in config
            .gains
            .kp_nm_per_rad
            .iter()
            .chain(&config.gains.kd_nms_per_rad)
        {
            if !(g.is_finite() && *g >= 0.0) {
                return Err(SimError::Invalid {
                    field: "gains",
                    value: *g,
                });
            }
        }
        config.scene.validate()?;

        let mut world = PhysicsWorld::new();
        world.gravity = RVector::new(0.0, 0.0, -config.gravity_m_s2);
        world.integration_parameters.dt = config.dt_s;
        world.integration_parameters.num_solver_iterations = config.solver_iterations.max(1);

        let arm_groups = InteractionGroups::new(ARM_GROUP, SCENE_GROUP, InteractionTestMode::And);
        let scene_groups = InteractionGroups::new(SCENE_GROUP, ARM_GROUP, InteractionTestMode::And);

        // Scene: static boxes and the floor.
        if let Some(floor) = config.scene.floor {
            let thickness = 0.1;
            world.insert_collider(
                ColliderBuilder::cuboid(50.0, 50.0, thickness)
                    .translation(RVector::new(0.0, 0.0, floor.height_m - thickness))
                    .friction(0.8)
                    .collision_groups(scene_groups),
                None,
            );
        }
        for o in &config.scene.objects {
            let pose = Isometry3::from_parts(
                Vector3::from(o.center_m).into(),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), o.yaw_rad),
            );
            let [hx, hy, hz] = o.half_extents_m;
            world.insert_collider(
                ColliderBuilder::cuboid(hx, hy, hz)
                    .position(rpose(&pose))
                    .friction(o.friction)
                    .collision_groups(scene_groups),
                None,
            );
        }

        // The arm: a fixed root at the mount, then one dynamic body per link.
        let (link_poses, _) = model.link_poses(config.side, &config.initial_q_rad);
        let root_body =
            world.insert_body(RigidBodyBuilder::fixed().pose(rpose(&model.mount(config.side))));
        // Joint frames: rapier's revolute axis is the joint frame's x; Baxter's is the child
        // link's z. This rotation takes x to z.
        let x_to_z = Isometry3::from_parts(
            nalgebra::Translation3::identity(),
            UnitQuaternion::from_axis_angle(&Vector3::y_axis(), -std::f64::consts::FRAC_PI_2),
        );
        let mut parent = root_body;
        let mut joint_handles = Vec::with_capacity(JOINTS);
        let mut link_bodies = Vec::with_capacity(JOINTS);
        let mut arm_colliders = Vec::new();
        for (i, j) in model.joints.iter().enumerate() {
            let inertia = &j.inertia;
            let m = inertia.inertia_kg_m2;
            let mprops = MassProperties::with_inertia_matrix(
                rv(&inertia.com_m.coords),
                inertia.mass_kg,
                RMatrix::from_cols_array(&[
                    m[(0, 0)],
                    m[(1, 0)],
                    m[(2, 0)],
                    m[(0, 1)],
                    m[(1, 1)],
                    m[(2, 1)],
                    m[(0, 2)],
                    m[(1, 2)],
                    m[(2, 2)],
                ]),
            );
            let body = world.insert_body(
                RigidBodyBuilder::dynamic()
                    .pose(rpose(&link_poses[i]))
                    .additional_mass_properties(mprops)
                    .can_sleep(false),
            );
            for c in &j.colliders {
                let half_height = (c.length_m / 2.0 - c.radius_m).max(0.0);
                let h = world.insert_collider(
                    ColliderBuilder::capsule_z(half_height, c.radius_m)
                        .position(rpose(&c.pose))
                        .density(0.0)
                        .friction(0.6)
                        .collision_groups(arm_groups),
                    Some(body),
                );
                arm_colliders.push(h);
            }
            let joint = GenericJointBuilder::new(JointAxesMask::LOCKED_REVOLUTE_AXES)
                .local_frame1(rpose(&(j.origin * x_to_z)))
                .local_frame2(rpose(&x_to_z))
                .limits(JointAxis::AngX, [j.lower_rad, j.upper_rad])
                .motor_model(JointAxis::AngX, MotorModel::ForceBased)
                .motor_position(JointAxis::AngX, config.initial_q_rad[i], 0.0, 0.0)
                .motor_max_force(JointAxis::AngX, j.max_effort_nm)
                .build();
            let handle = world
                .insert_multibody_joint(parent, body, joint)
                .ok_or_else(|| SimError::Joint {
                    joint: j.name.clone(),
                })?;
            joint_handles.push(handle);
            link_bodies.push(body);
            parent = body;
        }
        let joint_handles: [MultibodyJointHandle; JOINTS] =
            joint_handles.try_into().map_err(|_| SimError::Joint {
                joint: "count".into(),
            })?;
        let link_bodies: [RigidBodyHandle; JOINTS] =
            link_bodies.try_into().map_err(|_| SimError::Joint {
                joint: "count".into(),
            })?;

        let mut arm = Self {
            world,
            joint_handles,
            link_bodies,
            root_body,
            arm_colliders,
            tool: model.tool,
            max_effort_nm: std::array::from_fn(|i| model.joints[i].max_effort_nm),
            targets_rad: config.initial_q_rad,
            enabled: false,
            steps: 0,
            dt_ns: (config.dt_s * 1e9).round() as u64,
            dropped_ns: 0,
            state: ArmState {
                stamp_ns: 0,
                q_rad: config.initial_q_rad,
                qd_rad_s: [0.0; JOINTS],
                ee_pose: None,
            },
            config,
        };
        let damping: [f64; JOINTS] = std::array::from_fn(|i| model.joints[i].damping_nms_per_rad);
        arm.set_joint_damping(&damping);
        arm.set_joint_positions(&arm.config.initial_q_rad.clone());
        if arm.config.start_enabled {
            arm.enabled = true;
            arm.apply_motors();
        }
        Ok(arm)
    }

    /// Simulated time, nanoseconds since the start (dropped intervals included).
    pub fn time_ns(&self) -> u64 {
        self.steps * self.dt_ns + self.dropped_ns
    }

    /// Time [`Arm::advance`] skipped because the simulation could not keep up, nanoseconds.
    pub fn dropped_ns(&self) -> u64 {
        self.dropped_ns
    }

    /// Physics steps run so far.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// The fixed physics step, nanoseconds.
    pub fn dt_ns(&self) -> u64 {
        self.dt_ns
    }

    /// The settings this simulation was built with.
    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    /// The current motor targets.
    pub fn targets_rad(&self) -> [f64; JOINTS] {
        self.targets_rad
    }

    fn set_joint_damping(&mut self, damping: &[f64; JOINTS]) {
        if let Some((mb, _)) = self.world.multibody_joints.get_mut(self.joint_handles[0]) {
            mb.forward_kinematics(&self.world.bodies, true);
        }
        for (i, h) in self.joint_handles.iter().enumerate() {
            if let Some((mb, link_id)) = self.world.multibody_joints.get_mut(*h) {
                let Some(id) = mb.link(link_id).map(|l| l.assembly_id()) else {
                    continue;
                };
                if let Some(d) = mb.damping_mut().get_mut(id) {
                    *d = damping[i];
                }
            }
        }
    }

    /// Teleports the arm to `q_rad` at rest (tests and resets; not physical).
    pub fn set_joint_positions(&mut self, q_rad: &[f64; JOINTS]) {
        // Let the multibody see that its root is fixed first: until then it counts six free
        // root dofs and the arm's dofs sit behind them.
        if let Some((mb, _)) = self.world.multibody_joints.get_mut(self.joint_handles[0]) {
            mb.forward_kinematics(&self.world.bodies, true);
        }
        let current = self.read_q();
        let mut ids = [0usize; JOINTS];
        for (i, h) in self.joint_handles.iter().enumerate() {
            if let Some((mb, link_id)) = self.world.multibody_joints.get(*h) {
                if let Some(link) = mb.link(link_id) {
                    ids[i] = link.assembly_id();
                }
            }
        }
        let Some((mb, _)) = self.world.multibody_joints.get_mut(self.joint_handles[0]) else {
            return;
        };
        let mut disp = vec![0.0; mb.ndofs()];
        for i in 0..JOINTS {
            if let Some(d) = disp.get_mut(ids[i]) {
                *d = q_rad[i] - current[i];
            }
        }
        mb.apply_displacements(&disp);
        mb.generalized_velocity_mut().fill(0.0);
        mb.forward_kinematics(&self.world.bodies, false);
        mb.update_rigid_bodies(&mut self.world.bodies, true);
        self.refresh_state();
    }

    fn read_q(&self) -> [f64; JOINTS] {
        let mut q = [0.0; JOINTS];
        for (i, h) in self.joint_handles.iter().enumerate() {
            if let Some((mb, link_id)) = self.world.multibody_joints.get(*h) {
                if let Some(link) = mb.link(link_id) {
                    q[i] = link.joint().coords()[3];
                }
            }
        }
        q
    }

    fn read_qd(&self) -> [f64; JOINTS] {
        let mut qd = [0.0; JOINTS];
        for (i, h) in self.joint_handles.iter().enumerate() {
            if let Some((mb, link_id)) = self.world.multibody_joints.get(*h) {
                if let Some(link) = mb.link(link_id) {
                    qd[i] = mb.joint_velocity(link)[0];
                }
            }
        }
        qd
    }

    fn refresh_state(&mut self) {
        let ee = self
            .world
            .bodies
            .get(self.link_bodies[JOINTS - 1])
            .map(|b| npose(b.position()) * self.tool);
        self.state = ArmState {
            stamp_ns: self.time_ns(),
            q_rad: self.read_q(),
            qd_rad_s: self.read_qd(),
            ee_pose: ee,
        };
    }

    fn apply_motors(&mut self) {
        let (kp, kd) = if self.enabled {
            (
                self.config.gains.kp_nm_per_rad,
                self.config.gains.kd_nms_per_rad,
            )
        } else {
            ([0.0; JOINTS], [0.0; JOINTS])
        };
        for i in 0..JOINTS {
            let target = self.targets_rad[i];
            let max = if self.enabled {
                self.max_effort_nm[i]
            } else {
                0.0
            };
            if let Some((mb, link_id)) = self.world.multibody_joints.get_mut(self.joint_handles[i])
            {
                if let Some(link) = mb.link_mut(link_id) {
                    link.joint
                        .data
                        .set_motor_position(JointAxis::AngX, target, kp[i], kd[i])
                        .set_motor_max_force(JointAxis::AngX, max);
                }
            }
        }
    }

    /// Model-based gravity compensation: for each joint, the torque that cancels gravity on
    /// all links beyond it, applied as an internal torque pair on the joint's two links.
    fn apply_gravity_compensation(&mut self) {
        let g = Vector3::new(0.0, 0.0, -self.config.gravity_m_s2);
        let mut axes = [Vector3::zeros(); JOINTS];
        let mut origins = [Point3::origin(); JOINTS];
        let mut weights = [(Point3::origin(), Vector3::zeros()); JOINTS];
        for (i, h) in self.link_bodies.iter().enumerate() {
            if let Some(b) = self.world.bodies.get(*h) {
                let p = npose(b.position());
                axes[i] = p.rotation * Vector3::z();
                origins[i] = Point3::from(p.translation.vector);
                weights[i] = (Point3::from(nv(b.center_of_mass())), g * b.mass());
            }
        }
        let active = self.enabled && self.config.gravity_compensation;
        for i in 0..JOINTS {
            let tau = if active {
                -(i..JOINTS)
                    .map(|j| {
                        (weights[j].0 - origins[i])
                            .cross(&weights[j].1)
                            .dot(&axes[i])
                    })
                    .sum::<f64>()
            } else {
                0.0
            };
            let couple = rv(&(axes[i] * tau));
            if let Some(b) = self.world.bodies.get_mut(self.link_bodies[i]) {
                if i == 0 || !active {
                    b.reset_torques(false);
                }
                b.add_torque(couple, false);
            }
            if i > 0 {
                if let Some(b) = self.world.bodies.get_mut(self.link_bodies[i - 1]) {
                    b.add_torque(-couple, false);
                }
            }
        }
    }

    /// Advances the simulation by one fixed step.
    pub fn step(&mut self) {
        // Torques accumulate in rapier until reset: rebuild them every step.
        for h in self.link_bodies {
            if let Some(b) = self.world.bodies.get_mut(h) {
                b.reset_torques(false);
            }
        }
        self.apply_gravity_compensation();
        self.world.step();
        self.steps += 1;
        self.refresh_state();
    }

    /// Steps `n` times.
    pub fn step_n(&mut self, n: u64) {
        for _ in 0..n {
            self.step();
        }
    }

    /// True when any arm collider touches the scene (a contact with positive impulse or
    /// penetration).
    pub fn in_contact(&self) -> bool {
        self.arm_colliders.iter().any(|c| {
            self.world
                .narrow_phase
                .contact_pairs_with(*c)
                .any(|pair| pair.has_any_active_contact())
        })
    }

    /// The pose of the arm mount (the multibody root) in the `base` frame.
    pub fn mount_pose(&self) -> Isometry3<f64> {
        self.world
            .bodies
            .get(self.root_body)
            .map(|b| npose(b.position()))
            .unwrap_or_else(Isometry3::identity)
    }
}

impl Arm for SimArm {
    fn joint_names(&self) -> [&'static str; JOINTS] {
        joint_names(self.config.side)
    }

    fn advance(&mut self, now_ns: u64) {
        let mut n = 0;
        while self.time_ns() + self.dt_ns <= now_ns {
            if n == self.config.max_catch_up_steps {
                let behind = now_ns - self.time_ns();
                self.dropped_ns += behind - behind % self.dt_ns;
                break;
            }
            self.step();
            n += 1;
        }
    }

    fn state(&self) -> Option<ArmState> {
        Some(self.state)
    }

    fn status(&self) -> ArmStatus {
        ArmStatus {
            enabled: self.enabled,
            fault: None,
            stale: false,
        }
    }

    fn command_positions(&mut self, q_target_rad: &[f64; JOINTS]) -> Result<(), ArmError> {
        if !self.enabled {
            return Err(ArmError::Disabled);
        }
        self.targets_rad = *q_target_rad;
        self.apply_motors();
        Ok(())
    }

    fn enable(&mut self) -> Result<(), ArmError> {
        if !self.enabled {
            // Hold where the arm is now, as a robot does when its motors come on.
            self.targets_rad = self.state.q_rad;
            self.enabled = true;
            self.apply_motors();
        }
        Ok(())
    }

    fn disable(&mut self) -> Result<(), ArmError> {
        self.enabled = false;
        self.apply_motors();
        Ok(())
    }

    fn reset(&mut self) -> Result<(), ArmError> {
        Ok(())
    }
}
