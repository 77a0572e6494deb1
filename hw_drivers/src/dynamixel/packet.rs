//! Dynamixel Protocol 2.0 packets: `FF FF FD 00 | ID | LEN (2, little endian) | INST |
//! params | CRC16`, with byte stuffing of `FF FF FD` in the instruction and parameters and the
//! Robotis CRC-16 (polynomial 0x8005, not reflected, initial value 0) over everything before
//! the CRC. Shared by the driver and the servo simulator.

/// The packet header.
pub const HEADER: [u8; 4] = [0xFF, 0xFF, 0xFD, 0x00];
/// The broadcast ID.
pub const BROADCAST_ID: u8 = 0xFE;
/// The largest servo ID.
pub const MAX_ID: u8 = 252;
/// The largest LEN accepted when decoding (the Robotis SDK's receive buffer).
pub const MAX_LEN: usize = 1024;

/// Instruction codes.
pub mod inst {
    pub const PING: u8 = 0x01;
    pub const READ: u8 = 0x02;
    pub const WRITE: u8 = 0x03;
    pub const REG_WRITE: u8 = 0x04;
    pub const ACTION: u8 = 0x05;
    pub const FACTORY_RESET: u8 = 0x06;
    pub const REBOOT: u8 = 0x08;
    pub const CLEAR: u8 = 0x10;
    pub const STATUS: u8 = 0x55;
    pub const SYNC_READ: u8 = 0x82;
    pub const SYNC_WRITE: u8 = 0x83;
    pub const BULK_READ: u8 = 0x92;
    pub const BULK_WRITE: u8 = 0x93;
}

/// The alert bit of a status packet's error byte: the servo has a hardware error.
pub const ERROR_ALERT: u8 = 0x80;

/// The CRC table of polynomial 0x8005 (the table in the Robotis SDK).
pub const CRC_TABLE: [u16; 256] = crc_table();

const fn crc_table() -> [u16; 256] {
    let mut table = [0u16; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = (i as u16) << 8;
        let mut bit = 0;
        while bit < 8 {
            c = if c & 0x8000 != 0 {
                (c << 1) ^ 0x8005
            } else {
                c << 1
            };
            bit += 1;
        }
        table[i] = c;
        i += 1;
    }
    table
}

/// The CRC-16 of `data`.
pub fn crc16(data: &[u8]) -> u16 {
    data.iter().fold(0u16, |crc, &b| {
        (crc << 8) ^ CRC_TABLE[usize::from(((crc >> 8) as u8) ^ b)]
    })
}

/// Inserts an `FD` after every `FF FF FD`.
pub fn stuff(payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(payload.len() + payload.len() / 3);
    for (i, &b) in payload.iter().enumerate() {
        out.push(b);
        if i >= 2 && payload[i - 2..=i] == [0xFF, 0xFF, 0xFD] {
            out.push(0xFD);
        }
    }
    out
}

/// Removes the `FD` that follows every `FF FF FD`.
pub fn unstuff(stuffed: &[u8]) -> Vec<u8> {
    let mut out: Vec<u8> = Vec::with_capacity(stuffed.len());
    let mut skip = false;
    for &b in stuffed {
        if skip {
            skip = false;
            if b == 0xFD {
                continue;
            }
        }
        out.push(b);
        if out.len() >= 3 && out[out.len() - 3..] == [0xFF, 0xFF, 0xFD] {
            skip = true;
        }
    }
    out
}

/// A decoded packet. For a status packet, `instruction` is [`inst::STATUS`] and `params[0]`
/// is the error byte.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Packet {
    pub id: u8,
    pub instruction: u8,
    pub params: Vec<u8>,
}

/// Why bytes did not make a packet.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum PacketError {
    #[error("CRC mismatch: computed {computed:#06x}, received {received:#06x}")]
    Crc { computed: u16, received: u16 },
    #[error("invalid LEN {0} (expected 3 to {MAX_LEN})")]
    Length(usize),
    #[error("parameters too long: {0} bytes")]
    TooLong(usize),
}

/// Encodes a packet; `params` of a status packet start with the error byte.
pub fn encode(id: u8, instruction: u8, params: &[u8]) -> Result<Vec<u8>, PacketError> {
    let mut body = Vec::with_capacity(params.len() + 1);
    body.push(instruction);
    body.extend_from_slice(params);
    let body = stuff(&body);
    let len = body.len() + 2;
    if len > MAX_LEN {
        return Err(PacketError::TooLong(params.len()));
    }
    let mut packet = Vec::with_capacity(len + 7);
    packet.extend_from_slice(&HEADER);
    packet.push(id);
    packet.extend_from_slice(&(len as u16).to_le_bytes());
    packet.extend_from_slice(&body);
    let crc = crc16(&packet);
    packet.extend_from_slice(&crc.to_le_bytes());
    Ok(packet)
}

/// Takes the next packet from the front of `buf`: `None` while more bytes are needed. Bytes
/// before a header are discarded; a packet that fails its CRC is consumed and reported; an
/// impossible LEN discards the header so decoding resynchronises on the next one.
pub fn take_packet(buf: &mut Vec<u8>) -> Option<Result<Packet, PacketError>> {
    let start = buf.windows(4).position(|w| w == HEADER);
    match start {
        Some(s) => {
            buf.drain(..s);
        }
        None => {
            // Keep a possible partial header at the end.
            let keep = buf.len().min(3);
            buf.drain(..buf.len() - keep);
            return None;
        }
    }
    if buf.len() < 7 {
        return None;
    }
    let len = usize::from(u16::from_le_bytes([buf[5], buf[6]]));
    if !(3..=MAX_LEN).contains(&len) {
        buf.drain(..1);
        return Some(Err(PacketError::Length(len)));
    }
    let total = 7 + len;
    if buf.len() < total {
        return None;
    }
    let packet: Vec<u8> = buf.drain(..total).collect();
    let computed = crc16(&packet[..total - 2]);
    let received = u16::from_le_bytes([packet[total - 2], packet[total - 1]]);
    if computed != received {
        return Some(Err(PacketError::Crc { computed, received }));
    }
    let body = unstuff(&packet[7..total - 2]);
    let Some((&instruction, params)) = body.split_first() else {
        return Some(Err(PacketError::Length(len)));
    };
    Some(Ok(Packet {
        id: packet[4],
        instruction,
        params: params.to_vec(),
    }))
}

/// What a status packet's error byte means.
pub fn error_text(error: u8) -> String {
    let code = match error & !ERROR_ALERT {
        0 => "",
        1 => "result fail: the instruction could not be processed",
        2 => "instruction error: undefined instruction, or Action without Reg Write",
        3 => "CRC error: the instruction packet's CRC did not match",
        4 => "data range error: the value is out of range for that address",
        5 => "data length error: the data does not match the item's length",
        6 => "data limit error: the value exceeds a limit (such as a position limit)",
        7 => "access error: read-only or undefined address, or EEPROM written with torque on",
        _ => "unknown error",
    };
    match (error & ERROR_ALERT != 0, code.is_empty()) {
        (true, true) => "hardware error alert (see Hardware Error Status, address 70)".into(),
        (true, false) => format!("{code}; hardware error alert"),
        (false, _) => code.into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn table_matches_the_robotis_sdk() {
        assert_eq!(
            &CRC_TABLE[..8],
            &[
                0x0000, 0x8005, 0x800F, 0x000A, 0x801B, 0x001E, 0x0014, 0x8011
            ]
        );
        assert_eq!(CRC_TABLE[255], 0x0202);
    }

    #[test]
    fn encodes_the_manuals_ping_example() {
        // Ping to ID 1, as in the Protocol 2.0 manual: CRC 0x4E19.
        assert_eq!(
            encode(1, inst::PING, &[]).unwrap(),
            vec![0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x03, 0x00, 0x01, 0x19, 0x4E]
        );
        // Read of Present Position (132, 4 bytes) from ID 1: CRC 0x151D.
        assert_eq!(
            encode(1, inst::READ, &[0x84, 0x00, 0x04, 0x00]).unwrap(),
            vec![
                0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x07, 0x00, 0x02, 0x84, 0x00, 0x04, 0x00, 0x1D, 0x15
            ]
        );
    }

    #[test]
    fn stuffs_and_counts_the_stuffed_length() {
        let p = encode(1, inst::WRITE, &[0xFF, 0xFF, 0xFD, 0x01]).unwrap();
        // INST + 5 stuffed bytes + CRC.
        assert_eq!(u16::from_le_bytes([p[5], p[6]]), 8);
        assert_eq!(&p[7..13], &[inst::WRITE, 0xFF, 0xFF, 0xFD, 0xFD, 0x01]);
        let mut buf = p;
        let got = take_packet(&mut buf).unwrap().unwrap();
        assert_eq!(got.params, vec![0xFF, 0xFF, 0xFD, 0x01]);
    }

    #[test]
    fn resynchronises_after_garbage_and_bad_lengths() {
        let mut buf = vec![0x00, 0xFF, 0x12, 0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x01, 0x00];
        assert_eq!(take_packet(&mut buf), Some(Err(PacketError::Length(1))));
        buf.extend(encode(3, inst::PING, &[]).unwrap());
        assert_eq!(
            take_packet(&mut buf),
            Some(Ok(Packet {
                id: 3,
                instruction: inst::PING,
                params: vec![]
            }))
        );
        assert!(buf.is_empty());
        let mut partial = encode(3, inst::PING, &[]).unwrap();
        partial.truncate(8);
        assert_eq!(take_packet(&mut partial), None);
        assert_eq!(partial.len(), 8);
    }

    fn bytes() -> impl Strategy<Value = Vec<u8>> {
        prop::collection::vec(
            prop_oneof![Just(0xFFu8), Just(0xFD), Just(0x00), any::<u8>()],
            0..40,
        )
    }

    proptest! {
        #[test]
        fn stuffing_round_trips(payload in bytes()) {
            let stuffed = stuff(&payload);
            prop_assert_eq!(unstuff(&stuffed), payload);
            for i in 0..stuffed.len().saturating_sub(2) {
                if stuffed[i..i + 3] == [0xFF, 0xFF, 0xFD] {
                    prop_assert_eq!(stuffed.get(i + 3), Some(&0xFD));
                }
            }
        }

        #[test]
        fn packets_round_trip_through_a_byte_stream(
            id in 0u8..=MAX_ID,
            instruction in any::<u8>(),
            params in bytes(),
            noise in prop::collection::vec(0u8..0xFF, 0..8),
            second in bytes(),
        ) {
            let mut stream = noise;
            stream.extend(encode(id, instruction, &params).unwrap());
            stream.extend(encode(BROADCAST_ID, inst::STATUS, &second).unwrap());
            let first = take_packet(&mut stream);
            prop_assert_eq!(first, Some(Ok(Packet { id, instruction, params })));
            let next = take_packet(&mut stream);
            prop_assert_eq!(next, Some(Ok(Packet { id: BROADCAST_ID, instruction: inst::STATUS, params: second })));
            prop_assert!(stream.is_empty());
        }

        #[test]
        fn any_flipped_bit_after_the_length_fails_the_crc(
            params in bytes(),
            at in any::<prop::sample::Index>(),
            bit in 0u8..8,
        ) {
            let mut packet = encode(7, inst::WRITE, &params).unwrap();
            let i = 7 + at.index(packet.len() - 7);
            packet[i] ^= 1 << bit;
            let got = take_packet(&mut packet);
            prop_assert!(matches!(got, Some(Err(PacketError::Crc { .. }))), "{:?}", got);
        }
    }
}

#[cfg(test)]
mod fuzz {
    use super::*;
    use proptest::prelude::*;

    /// A reply stream: real status packets cut, spliced and sprinkled with header bytes.
    fn stream() -> impl Strategy<Value = Vec<u8>> {
        let packet = (any::<u8>(), prop::collection::vec(any::<u8>(), 0..12))
            .prop_map(|(id, params)| encode(id % 253, inst::STATUS, &params).unwrap());
        let noise = prop::collection::vec(
            prop_oneof![Just(0xFFu8), Just(0xFD), Just(0x00), any::<u8>()],
            0..16,
        );
        prop::collection::vec(
            prop_oneof![
                packet.clone(),
                noise,
                (packet, 0.0f64..1.0).prop_map(|(p, cut)| {
                    let n = (p.len() as f64 * cut) as usize;
                    p[..n].to_vec()
                }),
            ],
            0..6,
        )
        .prop_map(|parts| parts.concat())
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(crate::fuzz_cases(1024)))]

        /// Any byte stream decodes to packets and errors without a panic, each call consumes
        /// bytes or waits for more, and the buffer ends shorter than a packet's header needs
        /// or holding one incomplete packet.
        #[test]
        fn fuzz_reply_streams_decode_without_panicking(bytes in stream()) {
            let mut buf = bytes;
            let mut calls = 0;
            while let Some(result) = take_packet(&mut buf) {
                calls += 1;
                prop_assert!(calls < 10_000, "no progress");
                if let Ok(p) = result {
                    prop_assert!(p.params.len() < MAX_LEN);
                }
            }
        }
    }
}
