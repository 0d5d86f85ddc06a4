//! The shared snapshot: the hub's [`SnapshotWriter`] and a consumer's [`SnapshotReader`], a
//! sequence lock over the words of [`crate::layout`]. Safe code over [`crate::abi`].

use std::fs::{File, OpenOptions};
use std::io;
use std::os::unix::fs::{MetadataExt, OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::sync::atomic::{fence, AtomicU64, Ordering};

use crate::abi::{current_uid, host_now_ns, SharedWords};
use crate::layout::*;

fn data_words(w: &[AtomicU64]) -> &[AtomicU64] {
    &w[HEADER_WORDS..HEADER_WORDS + DATA_WORDS]
}

/// The hub's side: creates the file (mode 0600) and publishes snapshots.
#[derive(Debug)]
pub struct SnapshotWriter {
    map: SharedWords,
    path: PathBuf,
    seq: u64,
    publish_count: u64,
}

impl SnapshotWriter {
    /// Creates a fresh file at `path` (atomically replacing an old hub's: readers of the old
    /// one see it go stale and reopen the path).
    pub fn create(path: &Path) -> io::Result<SnapshotWriter> {
        let tmp = path.with_extension(format!("tmp{}", std::process::id()));
        let _ = std::fs::remove_file(&tmp);
        let file =
            OpenOptions::new().read(true).write(true).create_new(true).mode(0o600).open(&tmp)?;
        file.set_len(TOTAL_SIZE as u64)?;
        let map = SharedWords::map(file, TOTAL_SIZE / 8, true)?;
        let header = Header {
            magic: MAGIC,
            layout_version: LAYOUT_VERSION,
            protocol_version: crate::PROTOCOL_VERSION,
            total_size: TOTAL_SIZE as u64,
            seq: 0,
            hub_pid: std::process::id(),
            _reserved: 0,
            hub_start_ns: host_now_ns(),
            heartbeat_ns: host_now_ns(),
            _pad: [0; 3],
        };
        let hw: &[u64] = bytemuck::cast_slice(bytemuck::bytes_of(&header));
        for (dst, src) in map.words().iter().zip(hw) {
            dst.store(*src, Ordering::Relaxed);
        }
        fence(Ordering::Release);
        std::fs::rename(&tmp, path)?;
        Ok(SnapshotWriter { map, path: path.to_path_buf(), seq: 0, publish_count: 0 })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Publishes one snapshot (its `publish_ns` and `publish_count` are set here).
    pub fn publish(&mut self, data: &SnapshotData) {
        let w = self.map.words();
        let seq = &w[SEQ_WORD];
        self.publish_count += 1;
        let mut d = *data;
        d.publish_ns = host_now_ns();
        d.publish_count = self.publish_count;
        self.seq += 1;
        seq.store(self.seq, Ordering::Relaxed);
        fence(Ordering::Release);
        let src: &[u64] = bytemuck::cast_slice(bytemuck::bytes_of(&d));
        let dst = data_words(w);
        // Only the used joints and calibrations: readers copy no more than that either.
        let used = PREFIX_WORDS + d.joint_count.min(MAX_JOINTS as u32) as usize * JOINT_WORDS;
        for i in 0..used {
            dst[i].store(src[i], Ordering::Relaxed);
        }
        let cal0 = PREFIX_WORDS + MAX_JOINTS * JOINT_WORDS;
        let cal_used = d.calibration_count.min(MAX_SYSTEMS as u32) as usize * CALIBRATION_WORDS;
        for i in cal0..cal0 + cal_used {
            dst[i].store(src[i], Ordering::Relaxed);
        }
        self.seq += 1;
        seq.store(self.seq, Ordering::Release);
        w[HEARTBEAT_WORD].store(d.publish_ns as u64, Ordering::Release);
    }

    /// Proves the hub alive without new data.
    pub fn heartbeat(&self) {
        self.map.words()[HEARTBEAT_WORD].store(host_now_ns() as u64, Ordering::Release);
    }

    /// Marks the file dead (heartbeat 0) so readers stop trusting it at once: for a clean exit.
    pub fn close(&self) {
        self.map.words()[HEARTBEAT_WORD].store(0, Ordering::Release);
    }
}

impl Drop for SnapshotWriter {
    fn drop(&mut self) {
        self.close();
    }
}

/// What a read found.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub enum ReadStatus {
    /// A consistent snapshot from a live hub was copied.
    Fresh,
    /// The hub has not proved alive for [`STALE_AFTER_MS`]: data copied but should not be used.
    Stale,
    /// No file, or it is not ours, or its layout differs.
    NoHub,
}

/// A consumer's side: maps the file read-only and copies consistent snapshots out. Reads never
/// block and never take a lock: a read that keeps colliding with writes gives up after
/// [`MAX_RETRIES`] and reports the previous copy as stale.
#[derive(Debug)]
pub struct SnapshotReader {
    path: PathBuf,
    map: Option<SharedWords>,
    hub_start_ns: i64,
    next_reopen_ns: i64,
    /// Bumped whenever a (new) file is mapped: a [`ReadMark`] of an older mapping never matches.
    map_generation: u64,
    /// Reads that hit a write in progress and retried.
    pub retries: u64,
}

/// Which snapshot a [`SnapshotReader::read_if_changed`] left in its `out`: the mapping and the
/// sequence number it was copied at. The default names no snapshot.
#[derive(Clone, Copy, PartialEq, Eq, Debug, Default)]
pub struct ReadMark {
    map_generation: u64,
    seq: u64,
}

pub const MAX_RETRIES: usize = 64;
/// How often a reader without a live hub looks at the path again.
pub const REOPEN_PERIOD_MS: i64 = 250;

impl SnapshotReader {
    /// A reader of `path`; opening is lazy, so this never fails.
    pub fn new(path: &Path) -> SnapshotReader {
        SnapshotReader {
            path: path.to_path_buf(),
            map: None,
            hub_start_ns: 0,
            next_reopen_ns: 0,
            map_generation: 0,
            retries: 0,
        }
    }

    fn open(path: &Path) -> io::Result<(SharedWords, i64)> {
        let file = File::open(path)?;
        let meta = file.metadata()?;
        if meta.uid() != current_uid() || meta.permissions().mode() & 0o077 != 0 {
            return Err(io::Error::new(
                io::ErrorKind::PermissionDenied,
                "shared file not private to this user",
            ));
        }
        let map = SharedWords::map(file, TOTAL_SIZE / 8, false)?;
        let w = map.words();
        fence(Ordering::Acquire);
        let magic = w[0].load(Ordering::Relaxed);
        let versions = w[1].load(Ordering::Relaxed);
        let size = w[2].load(Ordering::Relaxed);
        if magic != MAGIC
            || (versions & 0xffff_ffff) as u32 != LAYOUT_VERSION
            || size != TOTAL_SIZE as u64
        {
            return Err(io::Error::new(
                io::ErrorKind::InvalidData,
                "not an xrfusion snapshot of this layout",
            ));
        }
        let start = w[5].load(Ordering::Relaxed) as i64;
        Ok((map, start))
    }

    /// The hub's start time of the mapped file, if one is mapped.
    pub fn hub_start_ns(&self) -> Option<i64> {
        self.map.as_ref().map(|_| self.hub_start_ns)
    }

    /// Copies the newest snapshot into `out`.
    pub fn read(&mut self, out: &mut SnapshotData) -> ReadStatus {
        self.read_if_changed(out, &mut ReadMark::default())
    }

    /// [`SnapshotReader::read`] for a caller that keeps its copy: when `mark` says `out` already
    /// holds the snapshot the hub has now (same mapping, same even sequence number: no write
    /// since), nothing is copied. `mark` must be the one this reader left with this `out` (or
    /// the default); it is updated to what `out` holds after the call.
    pub fn read_if_changed(&mut self, out: &mut SnapshotData, mark: &mut ReadMark) -> ReadStatus {
        let now = host_now_ns();
        let alive = |m: &SharedWords| {
            let hb = m.words()[HEARTBEAT_WORD].load(Ordering::Acquire) as i64;
            hb != 0 && now - hb < STALE_AFTER_MS * 1_000_000
        };
        let usable = matches!(&self.map, Some(m) if alive(m));
        if !usable && now >= self.next_reopen_ns {
            // No hub, or a dead one: look again (a restarted hub replaces the file).
            self.next_reopen_ns = now + REOPEN_PERIOD_MS * 1_000_000;
            if let Ok((m, start)) = Self::open(&self.path) {
                if self.map.is_none() || start != self.hub_start_ns || alive(&m) {
                    self.map = Some(m);
                    self.hub_start_ns = start;
                    self.map_generation += 1;
                }
            }
        }
        let Some(map) = &self.map else {
            return ReadStatus::NoHub;
        };
        let fresh = alive(map);
        let w = map.words();
        let seq = &w[SEQ_WORD];
        let src = data_words(w);
        let dst: &mut [u64] = bytemuck::cast_slice_mut(bytemuck::bytes_of_mut(out));
        for attempt in 0..MAX_RETRIES {
            if attempt >= MAX_RETRIES / 2 {
                // Still torn after many spins: the writer was likely preempted mid-write on a
                // busy machine. Let it run instead of spinning against it (bounded: a few µs).
                std::thread::yield_now();
            }
            let s1 = seq.load(Ordering::Acquire);
            if s1 & 1 == 1 {
                self.retries += 1;
                std::hint::spin_loop();
                continue;
            }
            let here = ReadMark { map_generation: self.map_generation, seq: s1 };
            if *mark == here {
                // `out` holds exactly this snapshot: a write would have moved `seq` on.
                return if fresh { ReadStatus::Fresh } else { ReadStatus::Stale };
            }
            // From here `out` is being overwritten: it names no snapshot until the copy checks.
            *mark = ReadMark::default();
            for i in 0..PREFIX_WORDS {
                dst[i] = src[i].load(Ordering::Relaxed);
            }
            // Word 6 is `stages | joint_count << 32`, word 7 `calibration_count | _pad << 32`
            // (little-endian). Counts are clamped; a torn read is caught by the seq check.
            let joints = (dst[6] >> 32).min(MAX_JOINTS as u64) as usize;
            let cals = (dst[7] & 0xffff_ffff).min(MAX_SYSTEMS as u64) as usize;
            for i in PREFIX_WORDS..PREFIX_WORDS + joints * JOINT_WORDS {
                dst[i] = src[i].load(Ordering::Relaxed);
            }
            let cal0 = PREFIX_WORDS + MAX_JOINTS * JOINT_WORDS;
            for i in cal0..cal0 + cals * CALIBRATION_WORDS {
                dst[i] = src[i].load(Ordering::Relaxed);
            }
            fence(Ordering::Acquire);
            if seq.load(Ordering::Relaxed) == s1 {
                *mark = here;
                out.joint_count = out.joint_count.min(MAX_JOINTS as u32);
                out.calibration_count = out.calibration_count.min(MAX_SYSTEMS as u32);
                return if fresh { ReadStatus::Fresh } else { ReadStatus::Stale };
            }
            self.retries += 1;
        }
        ReadStatus::Stale
    }
}
