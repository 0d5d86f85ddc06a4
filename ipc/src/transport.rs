//! The control channel's transport: a Unix domain stream socket in a private directory, with
//! length-prefixed frames (u32 little-endian length, then that many bytes of JSON). A Windows
//! port replaces this module (named pipes) and [`crate::abi`]; nothing else names a socket.
//!
//! The directory is `$XRFUSION_RUNTIME_DIR` if set (tests use it to isolate hubs), else
//! `$XDG_RUNTIME_DIR/xrfusion`, else `/tmp/xrfusion-<uid>`. It is created with mode 0700 and
//! refused if another user owns it or others can enter it; the socket and the snapshot file in it
//! are mode 0600.

use std::io::{self, Read};
use std::os::unix::fs::{DirBuilderExt, MetadataExt, PermissionsExt};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::abi::current_uid;
use crate::control::Message;

/// Largest control frame accepted.
pub const MAX_FRAME: usize = 1 << 20;

/// The hub's private directory (created if missing, permissions checked).
pub fn runtime_dir() -> io::Result<PathBuf> {
    let dir = if let Some(d) = std::env::var_os("XRFUSION_RUNTIME_DIR") {
        PathBuf::from(d)
    } else if let Some(d) = std::env::var_os("XDG_RUNTIME_DIR").filter(|d| !d.is_empty()) {
        PathBuf::from(d).join("xrfusion")
    } else {
        std::env::temp_dir().join(format!("xrfusion-{}", current_uid()))
    };
    ensure_private_dir(&dir)?;
    Ok(dir)
}

/// Creates `dir` (0700) if needed and checks it is ours and private.
pub fn ensure_private_dir(dir: &Path) -> io::Result<()> {
    match std::fs::DirBuilder::new().recursive(true).mode(0o700).create(dir) {
        Ok(()) => {}
        Err(e) if e.kind() == io::ErrorKind::AlreadyExists => {}
        Err(e) => return Err(e),
    }
    let meta = std::fs::metadata(dir)?;
    if meta.uid() != current_uid() {
        return Err(io::Error::new(
            io::ErrorKind::PermissionDenied,
            format!("{} belongs to another user", dir.display()),
        ));
    }
    if meta.permissions().mode() & 0o077 != 0 {
        std::fs::set_permissions(dir, std::fs::Permissions::from_mode(0o700))?;
    }
    Ok(())
}

pub fn socket_path(dir: &Path) -> PathBuf {
    dir.join("hub.sock")
}

pub fn snapshot_path(dir: &Path) -> PathBuf {
    dir.join("snapshot.shm")
}

/// The hub's listening socket.
#[derive(Debug)]
pub struct Listener {
    inner: UnixListener,
    path: PathBuf,
}

impl Listener {
    /// Binds the socket in `dir`. A socket file left by a dead hub is replaced; a live hub's is
    /// an `AddrInUse` error.
    pub fn bind(dir: &Path) -> io::Result<Listener> {
        let path = socket_path(dir);
        if path.exists() {
            if UnixStream::connect(&path).is_ok() {
                return Err(io::Error::new(
                    io::ErrorKind::AddrInUse,
                    format!("another hub is serving {}", path.display()),
                ));
            }
            std::fs::remove_file(&path)?;
        }
        let inner = UnixListener::bind(&path)?;
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600))?;
        inner.set_nonblocking(true)?;
        Ok(Listener { inner, path })
    }

    /// A pending connection, if any (never blocks).
    pub fn accept(&self) -> io::Result<Option<Conn>> {
        match self.inner.accept() {
            Ok((s, _)) => {
                s.set_nonblocking(false)?;
                Ok(Some(Conn::new(s)?))
            }
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => Ok(None),
            Err(e) => Err(e),
        }
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for Listener {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// One end of a control connection.
#[derive(Debug)]
pub struct Conn {
    stream: UnixStream,
    buf: Vec<u8>,
    /// Well-framed messages that were not valid JSON of a known message (skipped, counted).
    pub malformed: u64,
}

impl Conn {
    fn new(stream: UnixStream) -> io::Result<Conn> {
        stream.set_write_timeout(Some(Duration::from_millis(200)))?;
        Ok(Conn { stream, buf: Vec::new(), malformed: 0 })
    }

    /// Connects to the hub serving `dir`.
    pub fn connect(dir: &Path) -> io::Result<Conn> {
        Conn::new(UnixStream::connect(socket_path(dir))?)
    }

    pub fn set_read_timeout(&self, t: Option<Duration>) -> io::Result<()> {
        self.stream.set_read_timeout(t)
    }

    pub fn send(&mut self, m: &Message) -> io::Result<()> {
        let body = serde_json::to_vec(m).map_err(io::Error::other)?;
        let mut frame = Vec::with_capacity(body.len() + 4);
        frame.extend_from_slice(&(body.len() as u32).to_le_bytes());
        frame.extend_from_slice(&body);
        crate::abi::send_all_nosignal(&self.stream, &frame).map_err(|e| {
            if e.kind() == io::ErrorKind::WouldBlock {
                io::Error::new(io::ErrorKind::TimedOut, "peer not reading")
            } else {
                e
            }
        })
    }

    /// The next message; `Ok(None)` on a read timeout (no complete frame yet), an error on EOF
    /// or a broken frame. A well-framed but undecodable message is skipped and counted in
    /// [`Conn::malformed`].
    pub fn recv(&mut self) -> io::Result<Option<Message>> {
        loop {
            if let Some(m) = self.take_frame()? {
                return Ok(Some(m));
            }
            let mut chunk = [0u8; 16 * 1024];
            match self.stream.read(&mut chunk) {
                Ok(0) => return Err(io::ErrorKind::UnexpectedEof.into()),
                Ok(n) => self.buf.extend_from_slice(&chunk[..n]),
                Err(e)
                    if matches!(e.kind(), io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut) =>
                {
                    return Ok(None)
                }
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => return Err(e),
            }
        }
    }

    fn take_frame(&mut self) -> io::Result<Option<Message>> {
        if self.buf.len() < 4 {
            return Ok(None);
        }
        let len = u32::from_le_bytes([self.buf[0], self.buf[1], self.buf[2], self.buf[3]]) as usize;
        if len > MAX_FRAME {
            return Err(io::Error::new(
                io::ErrorKind::InvalidData,
                format!("control frame of {len} bytes"),
            ));
        }
        if self.buf.len() < 4 + len {
            return Ok(None);
        }
        let m = serde_json::from_slice(&self.buf[4..4 + len]);
        self.buf.drain(..4 + len);
        match m {
            Ok(m) => Ok(Some(m)),
            Err(_) => {
                self.malformed += 1;
                self.take_frame()
            }
        }
    }
}
