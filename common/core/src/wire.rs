//! The state message on the wire (docs/wire.md, version 2): a 72-byte header, 6 N float64 (each
//! field over the N joints), a 16-byte keyed BLAKE2b MAC over everything before it; and the
//! receiver's checks, in the documented order, each failure counted by kind.
//!
//! The MAC is the RustCrypto `blake2` crate's, personalised `teleop.state.v2`; it equals
//! Python's `hashlib.blake2b(body, key=key, digest_size=16, person=PERSON)` (unkeyed for an empty
//! key), which tests/test_wire.py checks. The decoder never fails on bad bytes: it counts why.

use blake2::digest::consts::U16;
use blake2::digest::{FixedOutput, Mac, Update};
use blake2::Blake2bMac;

pub const MAGIC: u32 = 0x504F4C54; // b"TLOP" read as a little-endian u32
pub const VERSION: u16 = 2;
pub const HEAD: usize = 72; // the bytes before the values
pub const MAC_SIZE: usize = 16;
pub const MAX_JOINTS: usize = 256; // the joint count is one byte (joints − 1)
pub const V1_SIZE: usize = 108; // a version-1 peer's messages are recognised, to say so
pub const PERSON: &[u8] = b"teleop.state.v2"; // a tag for this message and no other
pub const KEY_MAX_BYTES: usize = 64; // BLAKE2b's longest key

/// Why a message was refused, in the order the checks run (`KINDS` names them).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reject {
    Size, Mac, Magic, Version, Session, Role, Nonfinite, Epoch, Stale, Speed, Force, Joints,
}

/// The rejection kinds by `Reject as usize`: the keys of `Decoder.rejections`.
pub const KINDS: [&str; 12] = ["size", "mac", "magic", "version", "session", "role", "nonfinite",
                               "epoch", "stale", "speed", "force", "joints"];

/// Bytes of a message of `joints` joints: 88 + 48 per joint.
pub fn size(joints: usize) -> usize {
    HEAD + 48 * joints + MAC_SIZE
}

pub fn check_joints(joints: usize) -> Result<(), String> {
    if (1..=MAX_JOINTS).contains(&joints) {
        Ok(())
    } else {
        Err(format!("a message carries 1-{MAX_JOINTS} joints, got {joints}"))
    }
}

/// The MAC under one key (empty: unkeyed, an integrity check only), set up once per link.
#[derive(Clone)]
pub struct Tagger(Blake2bMac<U16>);

impl Tagger {
    pub fn new(key: &[u8]) -> Result<Tagger, String> {
        if key.len() > KEY_MAX_BYTES {
            // checked here: blake2 0.11 refuses only keys beyond its block (128) and panics on
            // the ones between
            return Err(format!("a link key has at most {KEY_MAX_BYTES} bytes, got {}", key.len()));
        }
        let key = if key.is_empty() { None } else { Some(key) };
        Blake2bMac::<U16>::new_with_salt_and_personal(key, &[], PERSON)
            .map(Tagger)
            .map_err(|_| format!("a link key has at most {KEY_MAX_BYTES} bytes"))
    }

    pub fn tag(&self, body: &[u8]) -> [u8; MAC_SIZE] {
        let mut m = self.0.clone();
        Update::update(&mut m, body);
        m.finalize_fixed().into()
    }

    /// Whether `tag` is `body`'s (compared in constant time).
    pub fn verify(&self, body: &[u8], tag: &[u8]) -> bool {
        let mut m = self.0.clone();
        Update::update(&mut m, body);
        m.verify_slice(tag).is_ok()
    }
}

/// A message's fields but its values.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Header {
    pub role: u8,
    pub session: u32,
    pub flags: u32,
    pub epoch: u64,
    pub seq: u64,
    pub send_ns: u64,
    pub echo_epoch: u64,
    pub echo_seq: u64,
    pub echo_send_ns: u64,
    pub hold_ns: u64,
}

/// The wire bytes of a message into `out` (cleared first): `values` are x1, x2, u_f, a0, a1,
/// a2, each over the joints (6 N of them).
pub fn encode_into(out: &mut Vec<u8>, h: &Header, values: &[f64], tagger: &Tagger) -> Result<(), String> {
    let n = values.len() / 6;
    if !values.len().is_multiple_of(6) {
        return Err(format!("a message carries six values per joint, got {}", values.len()));
    }
    check_joints(n)?;
    out.clear();
    out.reserve(size(n));
    out.extend_from_slice(&MAGIC.to_le_bytes());
    out.extend_from_slice(&VERSION.to_le_bytes());
    out.push(h.role);
    out.push((n - 1) as u8);
    out.extend_from_slice(&h.session.to_le_bytes());
    out.extend_from_slice(&h.flags.to_le_bytes());
    for w in [h.epoch, h.seq, h.send_ns, h.echo_epoch, h.echo_seq, h.echo_send_ns, h.hold_ns] {
        out.extend_from_slice(&w.to_le_bytes());
    }
    for v in values {
        out.extend_from_slice(&v.to_le_bytes());
    }
    let tag = tagger.tag(out);
    out.extend_from_slice(&tag);
    Ok(())
}

fn u16_at(d: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([d[at], d[at + 1]])
}

fn u32_at(d: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([d[at], d[at + 1], d[at + 2], d[at + 3]])
}

fn u64_at(d: &[u8], at: usize) -> u64 {
    let mut b = [0u8; 8];
    b.copy_from_slice(&d[at..at + 8]);
    u64::from_le_bytes(b)
}

/// Value `i` (field-major: field × N + joint) of a message.
pub fn value(d: &[u8], i: usize) -> f64 {
    f64::from_bits(u64_at(d, HEAD + 8 * i))
}

fn header(d: &[u8]) -> Header {
    Header { role: d[6], session: u32_at(d, 8), flags: u32_at(d, 12), epoch: u64_at(d, 16),
             seq: u64_at(d, 24), send_ns: u64_at(d, 32), echo_epoch: u64_at(d, 40),
             echo_seq: u64_at(d, 48), echo_send_ns: u64_at(d, 56), hold_ns: u64_at(d, 64) }
}

/// What a remote state may physically be (inf: not checked).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Limits {
    pub max_speed: f64, // deg/s, reported or implied by successive positions
    pub max_force: f64, // |u_f|, force units
    pub slack_s: f64,   // timing uncertainty between a sample's reading and its send
}

pub const NO_LIMITS: Limits = Limits { max_speed: f64::INFINITY, max_force: f64::INFINITY, slack_s: 0.0 };

/// None if a state (every joint's x1, x2, u_f) is physically possible after the previous
/// accepted sample `prev` = (x1 of each joint, send_ns) of the same epoch, else why not.
pub fn plausible(lim: &Limits, x1: &[f64], x2: &[f64], u_f: &[f64], prev: Option<(&[f64], u64)>,
                 send_ns: u64) -> Option<Reject> {
    let vmax = lim.max_speed;
    if x2.iter().any(|v| v.abs() > vmax) {
        return Some(Reject::Speed);
    }
    if let Some((px, pns)) = prev {
        if vmax < f64::INFINITY {
            let dt = send_ns.saturating_sub(pns) as f64 * 1e-9;
            let reach = vmax * (dt + lim.slack_s);
            if x1.iter().zip(px).any(|(a, b)| (a - b).abs() > reach) {
                return Some(Reject::Speed);
            }
        }
    }
    if u_f.iter().any(|f| f.abs() > lim.max_force) {
        return Some(Reject::Force);
    }
    None
}

/// Checks and decodes the messages of one remote role of one session: follows the peer's
/// newest epoch and, within it, the newest accepted sequence number.
pub struct Decoder {
    pub session: u32,
    pub role: u8,
    pub joints: usize,
    pub limits: Limits,
    hello_flag: u32,   // a hello's zero values are no position to check the next against
    tagger: Tagger,
    size: usize,
    pub peer_joints: usize, // the joint count of a peer's rejected messages (diagnosis)
    pub peer_epoch: u64,    // the peer's epoch followed (0: none yet)
    pub newest_seq: u64,
    pub restarts: u64,      // newer epochs after the first
    prev_x1: Vec<f64>,      // of the newest accepted, when `has_prev`
    prev_ns: u64,
    has_prev: bool,
    pub accepted: u64,
    pub rejections: [u64; KINDS.len()],
    pub rejected: u64,      // every rejection so far, of any kind (never reset)
}

impl Decoder {
    pub fn new(session: u32, role: u8, key: &[u8], limits: Limits, joints: usize, hello_flag: u32)
               -> Result<Decoder, String> {
        check_joints(joints)?;
        Ok(Decoder { session, role, joints, limits, hello_flag, tagger: Tagger::new(key)?,
                     size: size(joints), peer_joints: 0, peer_epoch: 0, newest_seq: 0, restarts: 0,
                     prev_x1: vec![0.0; joints], prev_ns: 0, has_prev: false, accepted: 0,
                     rejections: [0; KINDS.len()], rejected: 0 })
    }

    pub fn reject(&mut self, why: Reject) {
        self.rejections[why as usize] += 1;
        self.rejected += 1;
    }

    /// The header of the message in `raw` (its values: `value(raw, i)`), or None, counted.
    pub fn decode(&mut self, raw: &[u8]) -> Option<Header> {
        match self.check(raw) {
            Ok(h) => Some(h),
            Err(why) => {
                self.reject(why);
                None
            }
        }
    }

    fn check(&mut self, raw: &[u8]) -> Result<Header, Reject> {
        let magic = MAGIC.to_le_bytes();
        if raw.len() != self.size {
            // a version-1 peer, or one with another number of joints, is named as such (a
            // diagnosis only: nothing of it is used)
            if raw.len() == V1_SIZE && raw[..4] == magic {
                return Err(Reject::Version);
            }
            if raw.len() >= 8 && raw[..4] == magic && raw.len() == size(raw[7] as usize + 1) {
                self.peer_joints = raw[7] as usize + 1;
                return Err(Reject::Joints);
            }
            return Err(Reject::Size);
        }
        let nb = self.size - MAC_SIZE;
        if !self.tagger.verify(&raw[..nb], &raw[nb..]) {
            return Err(Reject::Mac);
        }
        if u32_at(raw, 0) != MAGIC {
            return Err(Reject::Magic);
        }
        if u16_at(raw, 4) != VERSION {
            return Err(Reject::Version);
        }
        let h = header(raw);
        if h.session != self.session {
            return Err(Reject::Session);
        }
        if h.role != self.role {
            return Err(Reject::Role);
        }
        let n = self.joints;
        if raw[7] as usize != n - 1 {
            return Err(Reject::Joints); // the same size with other fields: not a real peer
        }
        if !(0..6 * n).all(|i| value(raw, i).is_finite()) {
            return Err(Reject::Nonfinite);
        }
        if h.epoch == 0 || h.epoch < self.peer_epoch {
            return Err(Reject::Epoch);
        }
        let same = h.epoch == self.peer_epoch;
        if same && h.seq <= self.newest_seq {
            return Err(Reject::Stale);
        }
        let col = |f: usize| -> Vec<f64> { (0..n).map(|j| value(raw, f * n + j)).collect() };
        let (x1, x2, u_f) = (col(0), col(1), col(2));
        let prev = (same && self.has_prev).then_some((&self.prev_x1[..], self.prev_ns));
        if let Some(why) = plausible(&self.limits, &x1, &x2, &u_f, prev, h.send_ns) {
            return Err(why);
        }
        if !same {
            if self.peer_epoch != 0 {
                self.restarts += 1;
            }
            self.peer_epoch = h.epoch;
        }
        self.newest_seq = h.seq;
        self.has_prev = h.flags & self.hello_flag == 0;
        self.prev_x1.copy_from_slice(&x1);
        self.prev_ns = h.send_ns;
        self.accepted += 1;
        Ok(h)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const KEY: [u8; 32] = {
        let mut k = [0u8; 32];
        let mut i = 0;
        while i < 32 {
            k[i] = i as u8;
            i += 1;
        }
        k
    };
    const HELLO: u32 = 1 << 2;

    fn hex(b: &[u8]) -> String {
        b.iter().map(|x| format!("{x:02x}")).collect()
    }

    /// Tags computed by Python's hashlib.blake2b(..., digest_size=16, person=b"teleop.state.v2").
    #[test]
    fn the_mac_is_pythons_blake2b_keyed_and_unkeyed() {
        assert_eq!(hex(&Tagger::new(&KEY).unwrap().tag(b"abc")), "829acf27c1452e1e92ee3dede6fd9653");
        assert_eq!(hex(&Tagger::new(&[]).unwrap().tag(b"abc")), "c263258f616cd498566f7b6748dcfdc2");
        let long: Vec<u8> = (0..64).collect();
        let body: Vec<u8> = (0..120).collect();
        assert_eq!(hex(&Tagger::new(&long).unwrap().tag(&body)), "891659137de0da71907285be7eaac8e9");
        assert!(Tagger::new(&[0; 65]).is_err());
    }

    fn header(seq: u64, epoch: u64) -> Header {
        Header { role: 1, session: 0xDEAD_BEEF, flags: 3, epoch, seq, send_ns: seq.wrapping_mul(1_000),
                 echo_epoch: 9, echo_seq: 7, echo_send_ns: 111, hold_ns: 222 }
    }

    fn msg(h: &Header, values: &[f64], key: &[u8]) -> Vec<u8> {
        let mut out = Vec::new();
        encode_into(&mut out, h, values, &Tagger::new(key).unwrap()).unwrap();
        out
    }

    fn decoder(joints: usize, limits: Limits) -> Decoder {
        Decoder::new(0xDEAD_BEEF, 1, &KEY, limits, joints, HELLO).unwrap()
    }

    const ONE: [f64; 6] = [1.5, -2.25, 0.125, 3.0, 4.0, 5.0];

    #[test]
    fn the_layout_is_the_documented_one_and_round_trips() {
        let h = header(0x0102030405060708, 77);
        let d = msg(&h, &ONE, &KEY);
        assert_eq!(d.len(), 136);
        assert_eq!(&d[..4], b"TLOP");
        assert_eq!((u16_at(&d, 4), d[6], d[7]), (2, 1, 0));
        assert_eq!(d[24..32], [8, 7, 6, 5, 4, 3, 2, 1]);
        assert_eq!(value(&d, 0), 1.5);
        let mut dec = decoder(1, NO_LIMITS);
        assert_eq!(dec.decode(&d), Some(h));
        assert_eq!((0..6).map(|i| value(&d, i)).collect::<Vec<_>>(), ONE);
        assert_eq!((dec.accepted, dec.newest_seq, dec.peer_epoch, dec.rejected), (1, h.seq, 77, 0));
    }

    fn rejects(dec: &mut Decoder, d: &[u8], why: Reject) {
        let before = dec.rejections;
        assert_eq!(dec.decode(d), None);
        let mut want = before;
        want[why as usize] += 1;
        assert_eq!(dec.rejections, want, "{why:?}");
    }

    fn resign(mut d: Vec<u8>) -> Vec<u8> {
        let nb = d.len() - MAC_SIZE;
        let tag = Tagger::new(&KEY).unwrap().tag(&d[..nb]);
        d[nb..].copy_from_slice(&tag);
        d
    }

    #[test]
    fn each_rejection_is_counted_by_kind() {
        let mut dec = decoder(1, NO_LIMITS);
        let good = msg(&header(5, 77), &ONE, &KEY);
        rejects(&mut dec, &good[..135], Reject::Size);
        rejects(&mut dec, &[], Reject::Size);
        let mut v1 = good[..4].to_vec();
        v1.resize(V1_SIZE, 0);
        rejects(&mut dec, &v1, Reject::Version);
        let mut flipped = good.clone();
        flipped[60] ^= 1;
        rejects(&mut dec, &flipped, Reject::Mac);
        rejects(&mut dec, &msg(&header(5, 77), &ONE, &[7; 32]), Reject::Mac);
        rejects(&mut dec, &msg(&header(5, 77), &ONE, &[]), Reject::Mac);
        let mut m = good.clone();
        m[0] = b'X';
        rejects(&mut dec, &resign(m), Reject::Magic);
        let mut m = good.clone();
        m[4] = 1;
        rejects(&mut dec, &resign(m), Reject::Version);
        rejects(&mut dec, &msg(&Header { session: 1, ..header(5, 77) }, &ONE, &KEY), Reject::Session);
        rejects(&mut dec, &msg(&Header { role: 2, ..header(5, 77) }, &ONE, &KEY), Reject::Role);
        let mut nan = ONE;
        nan[5] = f64::NEG_INFINITY;
        rejects(&mut dec, &msg(&header(5, 77), &nan, &KEY), Reject::Nonfinite);
        rejects(&mut dec, &msg(&header(5, 0), &ONE, &KEY), Reject::Epoch);
        let eight = msg(&header(5, 77), &[0.5; 48], &KEY);
        rejects(&mut dec, &eight, Reject::Joints);
        assert_eq!(dec.peer_joints, 8);
        assert_eq!((dec.accepted, dec.rejected), (0, 13));
        // the joint count is authenticated: one byte changed, the MAC fails
        let mut two = msg(&header(5, 77), &[0.5; 12], &KEY);
        two[7] = 0;
        rejects(&mut decoder(2, NO_LIMITS), &two, Reject::Mac);
    }

    #[test]
    fn stale_sequence_numbers_restarts_and_replays() {
        let mut dec = decoder(1, NO_LIMITS);
        assert!(dec.decode(&msg(&header(10, 77), &ONE, &KEY)).is_some());
        for seq in [10, 9, 0] {
            rejects(&mut dec, &msg(&header(seq, 77), &ONE, &KEY), Reject::Stale);
        }
        assert!(dec.decode(&msg(&header(1, 78), &ONE, &KEY)).is_some());   // a restart
        assert_eq!((dec.restarts, dec.peer_epoch), (1, 78));
        rejects(&mut dec, &msg(&header(6000, 77), &ONE, &KEY), Reject::Epoch);
        assert!(dec.decode(&msg(&header(2, 78), &ONE, &KEY)).is_some());
    }

    #[test]
    fn plausibility_of_every_joint_from_the_last_accepted_sample() {
        let lim = Limits { max_speed: 100.0, max_force: 10.0, slack_s: 0.001 };
        let mut dec = decoder(2, lim);
        let at = |seq: u64, ns: u64, x1: f64, x2: f64, f: f64, flags: u32| {
            let h = Header { send_ns: ns, flags, ..header(seq, 77) };
            msg(&h, &[0.0, x1, 0.0, x2, 0.0, f, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], &KEY)
        };
        assert!(dec.decode(&at(1, 0, 0.0, 0.0, 0.0, 0)).is_some());
        // 1 ms later: at most 100 deg/s × (1 + 1) ms = 0.2 deg
        assert!(dec.decode(&at(2, 1_000_000, 0.19, 50.0, 9.9, 0)).is_some());
        rejects(&mut dec, &at(3, 2_000_000, 5.0, 0.0, 0.0, 0), Reject::Speed);
        rejects(&mut dec, &at(4, 3_000_000, 0.2, 101.0, 0.0, 0), Reject::Speed);
        rejects(&mut dec, &at(5, 4_000_000, 0.2, 0.0, -10.5, 0), Reject::Force);
        assert!(dec.decode(&at(6, 60_000_000, 5.0, 0.0, 0.0, 0)).is_some());
        // a hello carries no position: the state after it is not checked against it
        assert!(dec.decode(&at(7, 60_000_001, 5.0, 0.0, 0.0, HELLO)).is_some());
        assert!(dec.decode(&at(8, 60_000_002, 40.0, 0.0, 0.0, 0)).is_some());
    }

    #[test]
    fn a_thousand_corrupted_messages_are_all_refused() {
        let mut dec = decoder(1, NO_LIMITS);
        let good = msg(&header(5, 77), &ONE, &KEY);
        let mut x = 12345u64;
        for i in 0..1000 {
            x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            let mut d = good.clone();
            let at = (x >> 33) as usize % d.len();
            d[at] ^= 1 << (i % 8);
            assert_eq!(dec.decode(&d), None);
        }
        assert_eq!((dec.rejections[Reject::Mac as usize], dec.accepted), (1000, 0));
    }
}
