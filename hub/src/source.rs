//! One receiver thread per source: UDP in, readings out, everything counted.

use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicI64, AtomicU64, Ordering};
use std::sync::mpsc::{SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use xrfusion_protocols::{Counters, Decoder, Protocol, ReadingClass};

use crate::config::SourceConfig;
use crate::{guarded, Input, Shared};

/// A source's live counters (receiver thread writes, status reads).
#[derive(Debug, Default)]
pub(crate) struct SourceStats {
    pub packets: AtomicU64,
    pub bytes: AtomicU64,
    pub last_seen_ns: AtomicI64,
    /// Datagrams whose readings did not fit in the engine queue.
    pub dropped_queue_full: AtomicU64,
    /// Readings the config filters out (bones off, scaled devices off).
    pub filtered: AtomicU64,
    pub decoder_panics: AtomicU64,
    pub counters: Mutex<Counters>,
    pub vmc: Mutex<Option<xrfusion_protocols::vmc::VmcStatus>>,
    /// (window start ns, packets at start, last rate) for packets per second.
    pub rate: Mutex<(i64, u64, f64)>,
}

#[derive(Debug)]
pub(crate) struct SourceRuntime {
    pub cfg: SourceConfig,
    pub addr: SocketAddr,
    /// The receive buffer the kernel granted (bytes).
    pub recv_buffer_bytes: usize,
    pub stats: SourceStats,
}

impl SourceRuntime {
    pub fn new(cfg: SourceConfig, addr: SocketAddr, recv_buffer_bytes: usize) -> Self {
        SourceRuntime { cfg, addr, recv_buffer_bytes, stats: SourceStats::default() }
    }
}

/// A decoder we can also ask for VMC status.
enum AnyDecoder {
    Vmc(Box<xrfusion_protocols::vmc::VmcDecoder>),
    Other(Box<dyn Decoder>),
}

impl AnyDecoder {
    fn new(p: Protocol) -> Self {
        match p {
            Protocol::Vmc => AnyDecoder::Vmc(Box::default()),
            p => AnyDecoder::Other(p.decoder()),
        }
    }
    fn get(&mut self) -> &mut dyn Decoder {
        match self {
            AnyDecoder::Vmc(d) => d.as_mut(),
            AnyDecoder::Other(d) => d.as_mut(),
        }
    }
}

pub(crate) fn run(shared: Arc<Shared>, index: usize, sock: UdpSocket, tx: SyncSender<Input>) {
    let sh = shared.clone();
    guarded(&sh, "receiver", move || receive(&shared, index, sock, tx));
}

fn receive(shared: &Shared, index: usize, sock: UdpSocket, tx: SyncSender<Input>) {
    let src = &shared.sources[index];
    let st = &src.stats;
    let _ = sock.set_read_timeout(Some(Duration::from_millis(50)));
    let mut decoder = AnyDecoder::new(src.cfg.protocol);
    let mut buf = vec![0u8; 65_536];
    while !shared.stop.load(Ordering::Acquire) {
        let n = match sock.recv_from(&mut buf) {
            Ok((n, _)) => n,
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                continue
            }
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            // ICMP errors and the like: nothing to read, keep listening.
            Err(_) => {
                std::thread::sleep(Duration::from_millis(1));
                continue;
            }
        };
        let arrival_ns = xrfusion_ipc::host_now_ns();
        st.packets.fetch_add(1, Ordering::Relaxed);
        st.bytes.fetch_add(n as u64, Ordering::Relaxed);
        st.last_seen_ns.store(arrival_ns, Ordering::Relaxed);
        let mut readings = Vec::new();
        let ok = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            decoder.get().decode(&buf[..n], &mut readings);
        }));
        if ok.is_err() {
            // A decoder bug: count it, start from a clean decoder, drop the datagram.
            st.decoder_panics.fetch_add(1, Ordering::Relaxed);
            decoder = AnyDecoder::new(src.cfg.protocol);
            continue;
        }
        if let Ok(mut c) = st.counters.lock() {
            *c = decoder.get().counters();
        }
        if let AnyDecoder::Vmc(d) = &decoder {
            if let Ok(mut v) = st.vmc.lock() {
                *v = Some(d.status());
            }
        }
        let before = readings.len();
        readings.retain(|r| match r.class {
            ReadingClass::Bone => src.cfg.bones,
            ReadingClass::ScaledDevice => src.cfg.scaled_devices,
            _ => true,
        });
        st.filtered.fetch_add((before - readings.len()) as u64, Ordering::Relaxed);
        if readings.is_empty() {
            continue;
        }
        match tx.try_send(Input::Readings { source: index, arrival_ns, readings }) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) => {
                st.dropped_queue_full.fetch_add(1, Ordering::Relaxed);
            }
            Err(TrySendError::Disconnected(_)) => return,
        }
    }
}
