//! The SMPL-X body: the 55-joint tree, its rest skeleton, rotations and forward kinematics.

pub mod character;
pub mod face;
pub mod fk;
pub mod npy;
mod rest_data;
pub mod rotation;
pub mod skeleton;
pub mod smplx;

pub use fk::{forward_kinematics, Pose};
pub use skeleton::{joint, BodyPart, Skeleton, BODY_JOINT_COUNT, JOINT_COUNT, JOINT_NAMES, PARENTS};
