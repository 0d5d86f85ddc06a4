//! OSC framing, bounded: a datagram is checked for size and bundle shape without recursion
//! before `rosc` decodes it, then flattened into its messages with their bundle time tags.
//!
//! Limits (a datagram over any of them is dropped whole as [`DropReason::TooLarge`]):
//! [`MAX_DATAGRAM`] bytes, bundles nested at most [`MAX_BUNDLE_DEPTH`] deep, at most
//! [`MAX_MESSAGES`] messages. A real VMC frame with every bone and device is ~80 messages.

use rosc::{OscMessage, OscPacket, OscType};

use crate::DropReason;

/// Largest datagram accepted (the UDP payload limit).
pub const MAX_DATAGRAM: usize = 65_507;
/// Deepest bundle nesting accepted (VMC senders use one level).
pub const MAX_BUNDLE_DEPTH: usize = 8;
/// Most messages accepted in one datagram.
pub const MAX_MESSAGES: usize = 1024;

/// An OSC time tag as NTP 32.32 fixed point; `1` means "immediately".
pub type TimeTag = u64;

/// Checks size, nesting and element counts without recursion; `Malformed` if the bundle
/// structure is inconsistent (rosc would refuse it too).
pub fn check_shape(datagram: &[u8]) -> Result<(), DropReason> {
    if datagram.len() > MAX_DATAGRAM {
        return Err(DropReason::TooLarge);
    }
    // Stack of (end offset, depth) of open bundles; elements are walked in order.
    let mut stack: Vec<(usize, usize)> = Vec::new();
    let mut pos = 0usize;
    let mut end = datagram.len();
    let mut messages = 0usize;
    let mut depth = 0usize;
    loop {
        // One element occupies [pos, end).
        let el = &datagram[pos..end];
        if el.starts_with(b"#bundle\0") {
            depth += 1;
            if depth > MAX_BUNDLE_DEPTH {
                return Err(DropReason::TooLarge);
            }
            if el.len() < 16 {
                return Err(DropReason::Malformed);
            }
            stack.push((end, depth));
            pos += 16;
        } else {
            messages += 1;
            if messages > MAX_MESSAGES {
                return Err(DropReason::TooLarge);
            }
            pos = end;
        }
        // Advance to the next element of the innermost open bundle.
        loop {
            let Some(&(bundle_end, d)) = stack.last() else {
                return Ok(());
            };
            if pos >= bundle_end {
                stack.pop();
                continue;
            }
            depth = d;
            let Some(size) = datagram.get(pos..pos + 4) else {
                return Err(DropReason::Malformed);
            };
            let size = u32::from_be_bytes([size[0], size[1], size[2], size[3]]) as usize;
            let start = pos + 4;
            let Some(el_end) = start.checked_add(size).filter(|&e| e <= bundle_end) else {
                return Err(DropReason::Malformed);
            };
            pos = start;
            end = el_end;
            if size == 0 {
                // An empty element is not a packet.
                return Err(DropReason::Malformed);
            }
            break;
        }
    }
}

/// Decodes a datagram into its messages, each with the time tag of its innermost bundle
/// (`None` for a bare message). Shape limits are checked first.
pub fn decode(datagram: &[u8]) -> Result<Vec<(Option<TimeTag>, OscMessage)>, DropReason> {
    check_shape(datagram)?;
    let (_, packet) = rosc::decoder::decode_udp(datagram).map_err(|_| DropReason::Malformed)?;
    let mut out = Vec::new();
    let mut stack = vec![(None, packet)];
    while let Some((tag, p)) = stack.pop() {
        match p {
            OscPacket::Message(m) => out.push((tag, m)),
            OscPacket::Bundle(b) => {
                let t = ((b.timetag.seconds as u64) << 32) | b.timetag.fractional as u64;
                // Reverse so that messages come out in wire order.
                for c in b.content.into_iter().rev() {
                    stack.push((Some(t), c));
                }
            }
        }
    }
    Ok(out)
}

/// Reads an OSC number argument as f64: `f` and `d` only (VMC and VRChat send floats).
pub fn arg_f64(a: &OscType) -> Result<f64, DropReason> {
    match a {
        OscType::Float(v) => Ok(*v as f64),
        OscType::Double(v) => Ok(*v),
        _ => Err(DropReason::Malformed),
    }
}

pub fn arg_i32(a: &OscType) -> Result<i32, DropReason> {
    match a {
        OscType::Int(v) => Ok(*v),
        _ => Err(DropReason::Malformed),
    }
}

pub fn arg_str(a: &OscType) -> Result<&str, DropReason> {
    match a {
        OscType::String(s) => Ok(s),
        _ => Err(DropReason::Malformed),
    }
}

/// `n` floats starting at `args[from]`; missing or mistyped ones are `Malformed`, extra
/// arguments after them are ignored (as the VMC reference receiver does).
pub fn floats<const N: usize>(args: &[OscType], from: usize) -> Result<[f64; N], DropReason> {
    let mut out = [0.0; N];
    for (i, o) in out.iter_mut().enumerate() {
        *o = arg_f64(args.get(from + i).ok_or(DropReason::Malformed)?)?;
    }
    Ok(out)
}

/// Encodes a message (for senders: `xrfusion replay`, the demo, tests).
pub fn encode_message(addr: &str, args: Vec<OscType>) -> Vec<u8> {
    let p = OscPacket::Message(OscMessage { addr: addr.to_string(), args });
    rosc::encoder::encode(&p).unwrap_or_default()
}

/// Encodes a bundle of messages with time tag "immediately".
pub fn encode_bundle(messages: Vec<OscMessage>) -> Vec<u8> {
    let p = OscPacket::Bundle(rosc::OscBundle {
        timetag: rosc::OscTime { seconds: 0, fractional: 1 },
        content: messages.into_iter().map(OscPacket::Message).collect(),
    });
    rosc::encoder::encode(&p).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn msg(addr: &str) -> OscMessage {
        OscMessage { addr: addr.into(), args: vec![OscType::Float(1.0)] }
    }

    fn nest(depth: usize) -> Vec<u8> {
        let mut p = OscPacket::Message(msg("/a"));
        for _ in 0..depth {
            p = OscPacket::Bundle(rosc::OscBundle {
                timetag: rosc::OscTime { seconds: 0, fractional: 1 },
                content: vec![p],
            });
        }
        rosc::encoder::encode(&p).unwrap()
    }

    #[test]
    fn shapes() {
        assert_eq!(decode(&nest(0)).unwrap().len(), 1);
        assert_eq!(decode(&nest(MAX_BUNDLE_DEPTH)).unwrap().len(), 1);
        assert_eq!(decode(&nest(MAX_BUNDLE_DEPTH + 1)), Err(DropReason::TooLarge));
        assert_eq!(decode(&nest(3000)).err(), Some(DropReason::TooLarge));
        let many = encode_bundle((0..MAX_MESSAGES + 1).map(|_| msg("/a")).collect());
        assert_eq!(decode(&many).err(), Some(DropReason::TooLarge));
        let ok = encode_bundle((0..10).map(|i| msg(&format!("/a{i}"))).collect());
        let d = decode(&ok).unwrap();
        assert_eq!(d.iter().map(|(_, m)| m.addr.clone()).collect::<Vec<_>>()[3], "/a3");
        for cut in 0..ok.len() {
            let _ = decode(&ok[..cut]);
        }
        assert_eq!(decode(&[]).err(), Some(DropReason::Malformed));
    }
}
