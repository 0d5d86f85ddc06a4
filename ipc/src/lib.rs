//! Local IPC between the xrfusion hub and its consumers: the OpenXR layer inside every app and
//! the SteamVR driver inside vrserver.
//!
//! Two channels, side by side in one private directory ([`transport::runtime_dir`]):
//!
//! - **The snapshot** ([`shm`], layout in [`layout`]): a shared-memory file the hub rewrites
//!   after every engine step, under a sequence lock. A consumer's read is a lock-free copy of a
//!   few hundred words that never blocks the game's frame and never waits for the hub; a dead or
//!   hung hub shows as a stale heartbeat, and a restarted hub's new file is picked up on the next
//!   read.
//! - **The control channel** ([`control`] messages over [`transport`]): a consumer registers
//!   (kind, runtime, protocol version; a mismatch is refused with the reason and the consumer
//!   stays pass-through), then pushes its native device poses with their host times (and, where
//!   the runtime has its own hand or body tracking, its native hand or body joints); tools ask for the hub's
//!   status.
//!
//! [`skeleton`] converts the engine's fused skeleton to and from the layout and predicts it to
//! a consumer's frame time.
//!
//! [`client::Consumer`] wraps both for the layer, the driver and tools: it never blocks its
//! caller, counts what it drops, and reconnects to a restarted hub by itself.
//!
//! Platform: all `unsafe` (mmap, the clock, `send(MSG_NOSIGNAL)`) is in [`abi`]; the socket is
//! in [`transport`]. A Windows port replaces those two modules; the layout, the sequence lock
//! and the messages stay.

#[cfg(not(target_endian = "little"))]
compile_error!("the shared snapshot layout is little-endian");

pub mod abi;
pub mod client;
pub mod control;
pub mod layout;
pub mod shm;
pub mod skeleton;
pub mod transport;

pub use abi::host_now_ns;
pub use client::{query_status, Consumer, ConsumerConfig, ConsumerState, ConsumerStats};
pub use control::{
    BodyJointSet, ConsumerKind, DevicePose, HandSide, Message, NativeBody, NativeBodyJoint,
    NativeHand, NativeHandJoint, Role,
};
pub use layout::SnapshotData;
pub use shm::{ReadMark, ReadStatus, SnapshotReader, SnapshotWriter};

/// Sleeps until host time `due_ns` ([`host_now_ns`]'s clock): a coarse sleep, then yields for
/// sub-millisecond accuracy. For players and harnesses that pace real time on the host clock.
pub fn sleep_until(due_ns: i64) {
    loop {
        let left = due_ns - host_now_ns();
        if left <= 0 {
            return;
        }
        if left > 2_000_000 {
            std::thread::sleep(std::time::Duration::from_nanos((left - 1_000_000) as u64));
        } else {
            std::thread::yield_now();
        }
    }
}

/// The control protocol's version; a consumer announcing another one is refused.
pub const PROTOCOL_VERSION: u32 = 1;
