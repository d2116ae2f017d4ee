//! Unix domain stream socket and TCP loopback (TCP_NODELAY), plain blocking read/write.

use crate::util::now_ns;
use crate::{ObsBody, REPLY_BYTES, RttBody, reply_bytes};
use anyhow::{Context, Result, bail};
use std::io::{ErrorKind, Read, Write};
use std::net::{TcpListener, TcpStream};
use std::os::unix::net::{UnixListener, UnixStream};
use std::time::Duration;

pub fn uds_path(run: &str) -> String {
    format!("/tmp/murmur-bench-{run}.sock")
}

/// Server loop shared by UDS and TCP: 8-byte request in, 136-byte reply out, until EOF.
fn serve<S: Read + Write>(mut s: S) -> Result<()> {
    let mut req = [0u8; 8];
    loop {
        match s.read_exact(&mut req) {
            Ok(()) => {}
            Err(e) if e.kind() == ErrorKind::UnexpectedEof => return Ok(()),
            Err(e) if e.kind() == ErrorKind::ConnectionReset => return Ok(()),
            Err(e) => return Err(e.into()),
        }
        let seq = u64::from_ne_bytes(req);
        s.write_all(&reply_bytes(seq))?;
    }
}

pub fn uds_server(run: &str) -> Result<()> {
    let path = uds_path(run);
    let _ = std::fs::remove_file(&path);
    let l = UnixListener::bind(&path).with_context(|| format!("bind {path}"))?;
    println!("READY {path}");
    let (s, _) = l.accept()?;
    let r = serve(s);
    let _ = std::fs::remove_file(&path);
    r
}

pub fn tcp_server() -> Result<()> {
    let l = TcpListener::bind("127.0.0.1:0")?;
    println!("READY {}", l.local_addr()?.port());
    let (s, _) = l.accept()?;
    s.set_nodelay(true)?;
    serve(s)
}

/// Client side of one block for UDS (`info` = socket path) or TCP (`info` = port).
pub fn client(tcp: bool, info: &str, body: &mut RttBody<'_>) -> Result<()> {
    let mut s: Box<dyn RW> = if tcp {
        let s = TcpStream::connect(("127.0.0.1", info.parse::<u16>()?))?;
        s.set_nodelay(true)?;
        s.set_read_timeout(Some(Duration::from_secs(10)))?;
        Box::new(s)
    } else {
        let s = UnixStream::connect(info).with_context(|| format!("connect {info}"))?;
        s.set_read_timeout(Some(Duration::from_secs(10)))?;
        Box::new(s)
    };
    let mut rep = [0u8; REPLY_BYTES];
    let mut call = |seq: u64| -> Result<u64> {
        s.write_all(&seq.to_ne_bytes())?;
        s.read_exact(&mut rep)?;
        Ok(u64::from_ne_bytes(rep[0..8].try_into().unwrap()))
    };
    body(&mut call)
}

trait RW: Read + Write {}
impl<T: Read + Write> RW for T {}

// ------------------------------------------------------------------ observation delivery

/// Sender (peer): lock-step like the iceoryx2 sender. Waits for a 1-byte go/ack, sleeps `gap`,
/// fills the whole buffer, stamps CLOCK_MONOTONIC + seq in the first 16 bytes, `write_all`.
pub fn obs_sender(run: &str, size: usize, gap: Duration) -> Result<()> {
    let path = uds_path(run);
    let _ = std::fs::remove_file(&path);
    let l = UnixListener::bind(&path).with_context(|| format!("bind {path}"))?;
    println!("READY {path}");
    let (mut s, _) = l.accept()?;
    let _ = std::fs::remove_file(&path);
    let mut buf = vec![0u8; size];
    let mut one = [0u8; 1];
    let mut seq: u64 = 0;
    loop {
        match s.read_exact(&mut one) {
            Ok(()) => {}
            Err(e)
                if matches!(
                    e.kind(),
                    ErrorKind::UnexpectedEof | ErrorKind::ConnectionReset
                ) =>
            {
                return Ok(());
            }
            Err(e) => return Err(e.into()),
        }
        std::thread::sleep(gap);
        buf.fill((seq & 0xff) as u8); // "produce" the observation (as the iceoryx2 sender does in place)
        buf[8..16].copy_from_slice(&seq.to_ne_bytes());
        buf[0..8].copy_from_slice(&now_ns().to_ne_bytes());
        match s.write_all(&buf) {
            Ok(()) => {}
            Err(e) if e.kind() == ErrorKind::BrokenPipe => return Ok(()),
            Err(e) => return Err(e.into()),
        }
        seq += 1;
    }
}

/// Receiver side of one block (parent): reads each message fully, then timestamps.
pub fn obs_receiver(info: &str, size: usize, body: &mut ObsBody<'_>) -> Result<()> {
    let s = UnixStream::connect(info).with_context(|| format!("connect {info}"))?;
    s.set_read_timeout(Some(Duration::from_secs(10)))?;
    let mut w = s.try_clone()?;
    let mut r = s;
    let mut buf = vec![0u8; size];
    let mut ack = || -> Result<()> {
        w.write_all(&[1u8])?;
        Ok(())
    };
    let mut recv = || -> Result<(u64, u64)> {
        r.read_exact(&mut buf)?;
        let t1 = now_ns();
        let ts = u64::from_ne_bytes(buf[0..8].try_into().unwrap());
        let seq = u64::from_ne_bytes(buf[8..16].try_into().unwrap());
        if ts == 0 {
            bail!("bad message");
        }
        Ok((t1.saturating_sub(ts), seq))
    };
    body(&mut ack, &mut recv)
}
