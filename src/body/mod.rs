//! The SMPL-X body: the 55-joint tree, its rest skeleton, rotations and forward kinematics.
//!
//! The skinned character (`character.rs`) holds its face blend shapes (`face_shapes.rs`,
//! the shapes and their file, below it); `face.rs` (making the default human's shapes
//! from its mesh) and `smplx.rs` (a user's SMPL-X model) build on the character.

pub mod character;
pub mod face;
pub mod face_shapes;
pub mod fk;
pub mod npy;
mod rest_data;
pub mod rotation;
pub mod skeleton;
pub mod smplx;

pub use fk::{forward_kinematics, Pose};
pub use skeleton::{joint, BodyPart, Skeleton, BODY_JOINT_COUNT, JOINT_COUNT, JOINT_NAMES, PARENTS};
