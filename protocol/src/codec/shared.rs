//! The wire forms of the types both directions carry ([`crate::common`]): a pose (the
//! command's target and the state's measured pose) and a role (the hello's and the
//! welcome's sender).
//!
//! Why here and not with either message: both `master_to_slave` and `slave_to_master` read
//! and write them, and neither direction owns them; one definition keeps their bytes and
//! their checks the same on both. The bytes are postcard's (see [`super`]) and part of the
//! protocol.

use super::{check_position, check_quaternion, DecodeError, EncodeError, Reader, Writer};
use crate::common::{Pose, Role};

/// Writes `pose`: `position_m` 3×f64 then `orientation_wxyz` 4×f64, each checked first.
pub(crate) fn write_pose(
    w: &mut Writer<'_>,
    pose: &Pose,
    position_field: &'static str,
    orientation_field: &'static str,
) -> Result<(), EncodeError> {
    check_position(position_field, &pose.position_m)?;
    check_quaternion(orientation_field, &pose.orientation_wxyz)?;
    w.f64s(position_field, &pose.position_m)?;
    w.f64s(orientation_field, &pose.orientation_wxyz)
}

/// Reads a pose written by [`write_pose`], with the same checks.
pub(crate) fn read_pose(
    r: &mut Reader<'_>,
    position_field: &'static str,
    orientation_field: &'static str,
) -> Result<Pose, DecodeError> {
    let position_m = r.f64s::<3>(position_field)?;
    check_position(position_field, &position_m)?;
    let orientation_wxyz = r.f64s::<4>(orientation_field)?;
    check_quaternion(orientation_field, &orientation_wxyz)?;
    Ok(Pose {
        position_m,
        orientation_wxyz,
    })
}

/// Writes `role` as its varint tag (master 0, slave 1).
pub(crate) fn write_role(
    w: &mut Writer<'_>,
    field: &'static str,
    role: Role,
) -> Result<(), EncodeError> {
    w.varint(field, role as u64)
}

/// Reads a role written by [`write_role`]; any other tag is an error naming `field`.
pub(crate) fn read_role(r: &mut Reader<'_>, field: &'static str) -> Result<Role, DecodeError> {
    match r.tag(field)? {
        0 => Ok(Role::Master),
        1 => Ok(Role::Slave),
        tag => Err(DecodeError::UnknownTag { field, tag }),
    }
}
