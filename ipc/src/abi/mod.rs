//! Every `unsafe` of the IPC crate: mapping the shared snapshot file and reading the host
//! clock. The rest of the crate is safe code over the [`SharedWords`] this module hands out.
//!
//! The transport is POSIX shared memory through a regular file in a private directory (usually
//! `$XDG_RUNTIME_DIR`, a tmpfs), mapped `MAP_SHARED`. A Windows port replaces this module (with
//! `CreateFileMapping`/`MapViewOfFile`) and `crate::transport` (named pipes); the layout and
//! the sequence lock above them stay.
#![allow(unsafe_code)]

use std::fs::File;
use std::io;
use std::os::fd::AsRawFd;
use std::sync::atomic::AtomicU64;

/// A shared mapping of a file, viewed as atomic 64-bit words.
#[derive(Debug)]
pub struct SharedWords {
    ptr: *mut AtomicU64,
    words: usize,
    /// Kept open for the life of the mapping (not needed by mmap, but keeps fstat possible).
    _file: File,
}

// SAFETY: the mapping is only ever accessed through `&[AtomicU64]`, which is `Sync`; the raw
// pointer is owned by this value and unmapped exactly once, in `drop`.
unsafe impl Send for SharedWords {}
// SAFETY: as above: shared access is through atomics only.
unsafe impl Sync for SharedWords {}

impl SharedWords {
    /// Maps the first `words * 8` bytes of `file`, read-write (`writable`) or read-only. The file
    /// must already be at least that long.
    pub fn map(file: File, words: usize, writable: bool) -> io::Result<SharedWords> {
        let len = words.checked_mul(8).filter(|&l| l > 0).ok_or(io::ErrorKind::InvalidInput)?;
        let meta = file.metadata()?;
        if meta.len() < len as u64 {
            return Err(io::Error::new(io::ErrorKind::InvalidData, "shared file too short"));
        }
        let prot = if writable { libc::PROT_READ | libc::PROT_WRITE } else { libc::PROT_READ };
        // SAFETY: a fresh mapping (addr NULL) of `len` bytes of an open file descriptor; the
        // kernel checks the descriptor, protection and length; failure is MAP_FAILED, handled.
        let ptr = unsafe {
            libc::mmap(std::ptr::null_mut(), len, prot, libc::MAP_SHARED, file.as_raw_fd(), 0)
        };
        if ptr == libc::MAP_FAILED {
            return Err(io::Error::last_os_error());
        }
        Ok(SharedWords { ptr: ptr.cast::<AtomicU64>(), words, _file: file })
    }

    /// The mapping as atomic words. Read-only mappings must only be loaded from, never stored
    /// to (a store would fault); the crate's reader only loads.
    pub fn words(&self) -> &[AtomicU64] {
        // SAFETY: `ptr` is page-aligned (so 8-aligned), points at `words * 8` mapped bytes that
        // stay mapped until `self` drops (the returned borrow cannot outlive `self`), and
        // `AtomicU64` has the size and alignment of `u64` with no invalid bit patterns. Other
        // processes may change these bytes at any time, which is why they are only ever
        // accessed as atomics.
        unsafe { std::slice::from_raw_parts(self.ptr, self.words) }
    }
}

impl Drop for SharedWords {
    fn drop(&mut self) {
        // SAFETY: `ptr`/`len` are exactly what mmap returned and nothing borrows the mapping
        // any more (`words()` borrows `self`).
        unsafe {
            libc::munmap(self.ptr.cast(), self.words * 8);
        }
    }
}

/// The host clock: `CLOCK_MONOTONIC` in nanoseconds (the clock `XrTime` converts to on Linux
/// through `XR_KHR_convert_timespec_time`, and that `std::time::Instant` uses).
pub fn host_now_ns() -> i64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    let r = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    if r != 0 {
        return 0;
    }
    ts.tv_sec * 1_000_000_000 + ts.tv_nsec
}

/// The real user id (for naming the fallback runtime directory and checking owners).
pub fn current_uid() -> u32 {
    // SAFETY: getuid has no preconditions and cannot fail.
    unsafe { libc::getuid() }
}

/// Writes all of `buf` to a socket without raising SIGPIPE when the peer is gone (the layer and
/// the driver live in host processes that may not ignore SIGPIPE).
pub fn send_all_nosignal(sock: &std::os::unix::net::UnixStream, mut buf: &[u8]) -> io::Result<()> {
    let fd = sock.as_raw_fd();
    while !buf.is_empty() {
        // SAFETY: `buf` is a valid readable slice for its length; `fd` is an open socket owned
        // by `sock`, which outlives the call.
        let n = unsafe { libc::send(fd, buf.as_ptr().cast(), buf.len(), libc::MSG_NOSIGNAL) };
        if n < 0 {
            let e = io::Error::last_os_error();
            if e.kind() == io::ErrorKind::Interrupted {
                continue;
            }
            return Err(e);
        }
        buf = &buf[n as usize..];
    }
    Ok(())
}
