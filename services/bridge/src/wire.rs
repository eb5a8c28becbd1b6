//! A bridged message on the wire, and the clock probe's answer.
//!
//! A message is a 32-byte header — `DCB1`, the kind, the sender's session, its sequence
//! number and its send stamp (the sender's CLOCK_MONOTONIC, ns) — then the payload in
//! postcard (serde's compact binary form). Postcard decoding checks every field, so bytes
//! from a peer can be refused but never misread as a message: the iceoryx2 types' raw bytes
//! are not sent, since a peer's bytes are not to be trusted as a `repr(C)` value.
//!
//! Pure: no I/O, unit-tested.

use dualcam_ipc::{
    Actuation, BlobList, ControlCommand, FRAME_MAX_BYTES, Frame, HeadAngles, Heartbeat,
    HostRequest, HostStatus, PlantState, PoseEstimate, Trace, Trigger,
};
use serde::{Serialize, de::DeserializeOwned};

/// The first four bytes of every message.
pub const MAGIC: [u8; 4] = *b"DCB1";
/// Bytes of the header.
pub const HEADER_BYTES: usize = 32;
/// The largest payload accepted (a blob list is about 1 KB in postcard; a compressed frame
/// at most its raw size and zstd's bound).
pub const MAX_PAYLOAD: usize = FRAME_MAX_BYTES + 64 * 1024;

/// What a message carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Kind {
    /// A tracker's blob list.
    Blobs,
    /// A service's heartbeat.
    Heartbeat,
    /// The simulation's common camera trigger (a split sim set: the plant on one host, a
    /// camera on the other).
    Trigger,
    /// A host's supervisor's table ([`HostStatus`]).
    Status,
    /// A request to the other host's supervisor ([`HostRequest`]).
    Request,
    /// A controller's command ([`ControlCommand`]: a flight controller's link on the other
    /// host).
    Command,
    /// A pose estimate ([`PoseEstimate`]).
    Pose,
    /// What a transmitter sent ([`Actuation`]: `transmitted`, `actuation`).
    Actuation,
    /// The simulated plant's truth ([`PlantState`]).
    Plant,
    /// A camera's frame ([`Frame`]): its fields in postcard, its pixels zstd-compressed
    /// ([`encode_frame`]); sent only while the peer subscribes, every `--frame-every`-th.
    Frames,
}

impl Kind {
    fn code(self) -> u8 {
        match self {
            Kind::Blobs => 1,
            Kind::Heartbeat => 2,
            Kind::Trigger => 3,
            Kind::Status => 4,
            Kind::Request => 5,
            Kind::Command => 6,
            Kind::Pose => 7,
            Kind::Actuation => 8,
            Kind::Plant => 9,
            Kind::Frames => 10,
        }
    }
    fn from_code(c: u8) -> Option<Self> {
        match c {
            1 => Some(Kind::Blobs),
            2 => Some(Kind::Heartbeat),
            3 => Some(Kind::Trigger),
            4 => Some(Kind::Status),
            5 => Some(Kind::Request),
            6 => Some(Kind::Command),
            7 => Some(Kind::Pose),
            8 => Some(Kind::Actuation),
            9 => Some(Kind::Plant),
            10 => Some(Kind::Frames),
            _ => None,
        }
    }
    /// The name on command lines (`blobs`, `heartbeat`).
    pub fn as_str(self) -> &'static str {
        match self {
            Kind::Blobs => "blobs",
            Kind::Heartbeat => "heartbeat",
            Kind::Trigger => "trigger",
            Kind::Status => "status",
            Kind::Request => "request",
            Kind::Command => "command",
            Kind::Pose => "pose",
            Kind::Actuation => "actuation",
            Kind::Plant => "plant",
            Kind::Frames => "frames",
        }
    }
    /// Every kind, in code order.
    pub const ALL: [Kind; 10] = [
        Kind::Blobs,
        Kind::Heartbeat,
        Kind::Trigger,
        Kind::Status,
        Kind::Request,
        Kind::Command,
        Kind::Pose,
        Kind::Actuation,
        Kind::Plant,
        Kind::Frames,
    ];
    /// Parses [`Kind::as_str`].
    pub fn parse(s: &str) -> Result<Self, UnknownKind> {
        Self::ALL
            .into_iter()
            .find(|k| k.as_str() == s)
            .ok_or_else(|| UnknownKind(s.to_string()))
    }
}

/// A name that is not a [`Kind`]'s.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("kind `{name}`: expected one of {}", Kind::ALL.map(Kind::as_str).join(", "), name = .0)]
pub struct UnknownKind(pub String);

/// The header of a message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Header {
    pub kind: Kind,
    /// The sending bridge's session (drawn at its start).
    pub session: u64,
    /// The sender's number for this topic, from 0.
    pub seq: u64,
    /// When the sender sent it, in the sender's clock (ns).
    pub sent_ns: u64,
}

/// Why bytes from the peer were refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    #[error("{0} bytes: shorter than the 32-byte header")]
    Short(usize),
    #[error("not a dualcam bridge message (magic {0:02x?})")]
    Magic([u8; 4]),
    #[error("unknown kind {0}")]
    Kind(u8),
    #[error("a {got} message where {want} was expected")]
    WrongKind {
        got: &'static str,
        want: &'static str,
    },
    #[error("payload of {0} bytes, above the {MAX_PAYLOAD}-byte limit")]
    TooLarge(usize),
    #[error("payload does not decode: {0}")]
    Payload(String),
}

/// A type a bridge carries: its kind and its stamps (which are converted between clocks).
pub trait Carried: Serialize + DeserializeOwned + Copy + std::fmt::Debug + 'static {
    const KIND: Kind;
    /// Applies `f` to every CLOCK_MONOTONIC stamp the value holds (0, unset, is passed too;
    /// `f` keeps it 0).
    fn map_stamps(&mut self, f: &dyn Fn(u64) -> u64);
}

/// Applies `f` to every stamp of `t`.
pub fn map_trace(t: &mut Trace, f: &dyn Fn(u64) -> u64) {
    for s in [
        &mut t.capture_ns,
        &mut t.publish_ns,
        &mut t.tracked_ns,
        &mut t.estimated_ns,
        &mut t.controlled_ns,
        &mut t.transmitted_ns,
    ] {
        *s = f(*s);
    }
}

/// A type whose only stamp is one field.
macro_rules! carried_with_stamp {
    ($($t:ty => $kind:ident: $field:ident),* $(,)?) => {$(
        impl Carried for $t {
            const KIND: Kind = Kind::$kind;
            fn map_stamps(&mut self, f: &dyn Fn(u64) -> u64) {
                self.$field = f(self.$field);
            }
        }
    )*};
}

carried_with_stamp!(
    Heartbeat => Heartbeat: stamp_ns,
    Trigger => Trigger: capture_ns,
    HostStatus => Status: stamp_ns,
    HostRequest => Request: stamp_ns,
    PlantState => Plant: stamp_ns,
);

/// A type whose only stamps are its [`Trace`]'s.
macro_rules! carried_with_trace {
    ($($t:ty => $kind:ident),* $(,)?) => {$(
        impl Carried for $t {
            const KIND: Kind = Kind::$kind;
            fn map_stamps(&mut self, f: &dyn Fn(u64) -> u64) {
                map_trace(&mut self.trace, f);
            }
        }
    )*};
}

carried_with_trace!(BlobList => Blobs, ControlCommand => Command, PoseEstimate => Pose, Actuation => Actuation);

/// The bytes of `value` with header `h` (its kind is `T`'s).
pub fn encode<T: Carried>(h: &Header, value: &T) -> Result<Vec<u8>, WireError> {
    let mut out = Vec::with_capacity(HEADER_BYTES + 1024);
    out.extend_from_slice(&MAGIC);
    out.push(T::KIND.code());
    out.extend_from_slice(&[0; 3]);
    out.extend_from_slice(&h.session.to_le_bytes());
    out.extend_from_slice(&h.seq.to_le_bytes());
    out.extend_from_slice(&h.sent_ns.to_le_bytes());
    let out = postcard::to_extend(value, out).map_err(|e| WireError::Payload(e.to_string()))?;
    if out.len() - HEADER_BYTES > MAX_PAYLOAD {
        return Err(WireError::TooLarge(out.len() - HEADER_BYTES));
    }
    Ok(out)
}

/// The header of a message and its payload's bytes.
pub fn header(bytes: &[u8]) -> Result<(Header, &[u8]), WireError> {
    if bytes.len() < HEADER_BYTES {
        return Err(WireError::Short(bytes.len()));
    }
    let magic: [u8; 4] = bytes[..4].try_into().expect("4 bytes");
    if magic != MAGIC {
        return Err(WireError::Magic(magic));
    }
    let kind = Kind::from_code(bytes[4]).ok_or(WireError::Kind(bytes[4]))?;
    let word = |i: usize| u64::from_le_bytes(bytes[i..i + 8].try_into().expect("8 bytes"));
    let payload = &bytes[HEADER_BYTES..];
    if payload.len() > MAX_PAYLOAD {
        return Err(WireError::TooLarge(payload.len()));
    }
    Ok((
        Header {
            kind,
            session: word(8),
            seq: word(16),
            sent_ns: word(24),
        },
        payload,
    ))
}

/// A whole message of type `T`.
pub fn decode<T: Carried>(bytes: &[u8]) -> Result<(Header, T), WireError> {
    let (h, payload) = header(bytes)?;
    if h.kind != T::KIND {
        return Err(WireError::WrongKind {
            got: h.kind.as_str(),
            want: T::KIND.as_str(),
        });
    }
    let (value, rest) =
        postcard::take_from_bytes::<T>(payload).map_err(|e| WireError::Payload(e.to_string()))?;
    if !rest.is_empty() {
        return Err(WireError::Payload(format!(
            "{} bytes after the value",
            rest.len()
        )));
    }
    Ok((h, value))
}

/// A frame's fields but its pixels, as they travel.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize)]
struct FrameMeta {
    camera: u8,
    pixel_format: u32,
    width: u32,
    height: u32,
    stride: u32,
    len: u32,
    trace: Trace,
    sim_time_ns: u64,
    head: HeadAngles,
}

/// The bytes of `frame` with header `h` (kind [`Kind::Frames`]): its fields in postcard, a
/// u32 of their length before them, then its used pixels compressed by zstd at `level`.
/// `trace` is sent in place of the frame's own (its stamps shifted by a test's offset).
pub fn encode_frame(
    h: &Header,
    frame: &Frame,
    trace: Trace,
    level: i32,
) -> Result<Vec<u8>, WireError> {
    let meta = FrameMeta {
        camera: frame.camera,
        pixel_format: frame.pixel_format,
        width: frame.width,
        height: frame.height,
        stride: frame.stride,
        len: frame.len,
        trace,
        sim_time_ns: frame.sim_time_ns,
        head: frame.head,
    };
    let meta = postcard::to_allocvec(&meta).map_err(|e| WireError::Payload(e.to_string()))?;
    let pixels = zstd::bulk::compress(frame.pixels(), level)
        .map_err(|e| WireError::Payload(format!("compressing the pixels: {e}")))?;
    let mut out = Vec::with_capacity(HEADER_BYTES + 4 + meta.len() + pixels.len());
    out.extend_from_slice(&MAGIC);
    out.push(Kind::Frames.code());
    out.extend_from_slice(&[0; 3]);
    out.extend_from_slice(&h.session.to_le_bytes());
    out.extend_from_slice(&h.seq.to_le_bytes());
    out.extend_from_slice(&h.sent_ns.to_le_bytes());
    out.extend_from_slice(&(meta.len() as u32).to_le_bytes());
    out.extend_from_slice(&meta);
    out.extend_from_slice(&pixels);
    if out.len() - HEADER_BYTES > MAX_PAYLOAD {
        return Err(WireError::TooLarge(out.len() - HEADER_BYTES));
    }
    Ok(out)
}

/// Decodes [`encode_frame`]'s bytes into `frame` in place (a loaned sample): every field is
/// written, the pixels past `len` zeroed. The peer's claims are checked: the geometry fits
/// the frame, `len` is `stride × height`, and the pixels decompress to exactly `len` bytes.
/// On an error `frame` may be partly written and must not be sent.
pub fn decode_frame(
    bytes: &[u8],
    frame: &mut std::mem::MaybeUninit<Frame>,
) -> Result<Header, WireError> {
    let (h, payload) = header(bytes)?;
    if h.kind != Kind::Frames {
        return Err(WireError::WrongKind {
            got: h.kind.as_str(),
            want: Kind::Frames.as_str(),
        });
    }
    if payload.len() < 4 {
        return Err(WireError::Payload("no frame fields".into()));
    }
    let n = u32::from_le_bytes(payload[..4].try_into().expect("4 bytes")) as usize;
    let rest = &payload[4..];
    if n > rest.len() {
        return Err(WireError::Payload(format!(
            "frame fields of {n} bytes in {} left",
            rest.len()
        )));
    }
    let meta: FrameMeta =
        postcard::from_bytes(&rest[..n]).map_err(|e| WireError::Payload(e.to_string()))?;
    let len = meta.len as usize;
    if meta.width > dualcam_ipc::FRAME_WIDTH
        || meta.height > dualcam_ipc::FRAME_HEIGHT
        || len > FRAME_MAX_BYTES
        || u64::from(meta.stride) * u64::from(meta.height) != len as u64
        || meta.stride < meta.width
    {
        return Err(WireError::Payload(format!(
            "a {}×{} frame of stride {} and {len} bytes does not fit a {}-byte frame",
            meta.width, meta.height, meta.stride, FRAME_MAX_BYTES
        )));
    }
    dualcam_ipc::FrameHeader {
        camera: meta.camera,
        pixel_format: meta.pixel_format,
        width: meta.width,
        height: meta.height,
        stride: meta.stride,
        len: meta.len,
        trace: meta.trace,
        sim_time_ns: meta.sim_time_ns,
        head: meta.head,
    }
    .write(frame);
    let data = Frame::pixels_of(frame);
    // SAFETY: the pixel array is zeroed whole first, so the slice made of it is initialised
    // bytes; nothing else refers to it.
    let data: &mut [u8; FRAME_MAX_BYTES] = unsafe {
        data.cast::<u8>().write_bytes(0, FRAME_MAX_BYTES);
        &mut *data
    };
    let got = zstd::bulk::decompress_to_buffer(&rest[n..], &mut data[..len])
        .map_err(|e| WireError::Payload(format!("the pixels do not decompress: {e}")))?;
    if got != len {
        return Err(WireError::Payload(format!(
            "the pixels decompress to {got} bytes, not the {len} the frame says"
        )));
    }
    Ok(h)
}

/// A clock probe's answer: when the probe arrived and when the answer left, in the
/// answering host's clock.
pub fn encode_answer(t2: u64, t3: u64) -> Vec<u8> {
    let mut v = Vec::with_capacity(16);
    v.extend_from_slice(&t2.to_le_bytes());
    v.extend_from_slice(&t3.to_le_bytes());
    v
}

/// Reads [`encode_answer`]'s bytes.
pub fn decode_answer(bytes: &[u8]) -> Result<(u64, u64), WireError> {
    if bytes.len() != 16 {
        return Err(WireError::Payload(format!(
            "a clock answer of {} bytes (16 expected)",
            bytes.len()
        )));
    }
    let w = |i: usize| u64::from_le_bytes(bytes[i..i + 8].try_into().expect("8 bytes"));
    Ok((w(0), w(8)))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn blobs() -> BlobList {
        let mut b = BlobList {
            camera: 1,
            count: 2,
            ..Default::default()
        };
        b.trace = Trace::new(42, 1_000);
        b.trace.publish_ns = 2_000;
        b.trace.tracked_ns = 3_000;
        b.blobs[0].u = 12.5;
        b.blobs[1].area = 77;
        b
    }

    #[test]
    fn a_blob_list_goes_through_and_keeps_its_header() {
        let h = Header {
            kind: Kind::Blobs,
            session: 0xabcdef,
            seq: 9,
            sent_ns: 123_456,
        };
        let bytes = encode(&h, &blobs()).unwrap();
        let (back_h, back) = decode::<BlobList>(&bytes).unwrap();
        assert_eq!(back_h, h);
        assert_eq!(back, blobs());
        assert!(bytes.len() < 2048, "{} bytes", bytes.len());
    }

    #[test]
    fn bytes_from_a_peer_are_refused_by_name_never_misread() {
        let h = Header {
            kind: Kind::Blobs,
            session: 1,
            seq: 0,
            sent_ns: 0,
        };
        let good = encode(&h, &blobs()).unwrap();
        assert_eq!(decode::<BlobList>(&good[..10]), Err(WireError::Short(10)));
        let mut bad = good.clone();
        bad[0] = b'X';
        assert!(matches!(decode::<BlobList>(&bad), Err(WireError::Magic(_))));
        let mut bad = good.clone();
        bad[4] = 200;
        assert_eq!(decode::<BlobList>(&bad), Err(WireError::Kind(200)));
        assert!(matches!(
            decode::<Heartbeat>(&good),
            Err(WireError::WrongKind { .. })
        ));
        // a payload cut short, or with bytes after it
        assert!(matches!(
            decode::<BlobList>(&good[..good.len() - 3]),
            Err(WireError::Payload(_))
        ));
        let mut long = good.clone();
        long.push(0);
        assert!(matches!(
            decode::<BlobList>(&long),
            Err(WireError::Payload(_))
        ));
        // every single-byte corruption of the payload decodes to an error or to a value,
        // never a panic
        for i in HEADER_BYTES..good.len() {
            let mut c = good.clone();
            c[i] ^= 0xff;
            let _ = decode::<BlobList>(&c);
        }
        assert_eq!(
            decode_answer(&[0; 15]),
            Err(WireError::Payload(
                "a clock answer of 15 bytes (16 expected)".into()
            ))
        );
    }

    #[test]
    fn stamps_are_mapped_and_unset_ones_stay_unset() {
        let mut b = blobs();
        b.map_stamps(&|s| if s == 0 { 0 } else { s + 10 });
        assert_eq!(
            (b.trace.capture_ns, b.trace.publish_ns, b.trace.tracked_ns),
            (1_010, 2_010, 3_010)
        );
        assert_eq!(b.trace.estimated_ns, 0);
        let mut hb = Heartbeat {
            stamp_ns: 5,
            ..Default::default()
        };
        hb.map_stamps(&|s| s * 2);
        assert_eq!(hb.stamp_ns, 10);
    }

    #[test]
    fn kinds_parse_and_the_answer_round_trips() {
        assert_eq!(Kind::parse("blobs"), Ok(Kind::Blobs));
        assert_eq!(Kind::parse("video"), Err(UnknownKind("video".into())));
        let e = UnknownKind("video".into()).to_string();
        assert!(e.contains("video") && e.contains("blobs, heartbeat"), "{e}");
        for k in Kind::ALL {
            assert_eq!(Kind::parse(k.as_str()), Ok(k));
            assert_eq!(Kind::from_code(k.code()), Some(k));
        }
        let t = Trigger {
            seq: 4,
            capture_ns: 99,
            ..Default::default()
        };
        let h = Header {
            kind: Kind::Trigger,
            session: 1,
            seq: 0,
            sent_ns: 5,
        };
        let (_, back) = decode::<Trigger>(&encode(&h, &t).unwrap()).unwrap();
        assert_eq!(back, t);
        assert_eq!(decode_answer(&encode_answer(7, 9)), Ok((7, 9)));
    }

    #[test]
    fn a_frame_crosses_compressed_and_its_claims_are_checked() {
        let mut f = Frame::boxed();
        f.camera = 1;
        f.pixel_format = dualcam_ipc::PIXEL_FORMAT_YUYV;
        (f.width, f.height, f.stride) = (640, 480, 1280);
        f.len = 1280 * 480;
        f.trace = Trace::new(7, 1_000);
        f.sim_time_ns = 33;
        for (i, b) in f.data.iter_mut().enumerate().take(f.len as usize) {
            *b = ((i / 1280) as u8).wrapping_add((i % 7) as u8);
        }
        let h = Header {
            kind: Kind::Frames,
            session: 3,
            seq: 11,
            sent_ns: 99,
        };
        let bytes = encode_frame(&h, &f, f.trace, 1).unwrap();
        assert!(bytes.len() < f.len as usize / 4, "{} bytes", bytes.len());
        let mut back = std::mem::MaybeUninit::<Frame>::uninit();
        let mut boxed = Box::new_uninit();
        assert_eq!(decode_frame(&bytes, &mut boxed).unwrap(), h);
        // SAFETY: decode_frame wrote every field.
        let got = unsafe { boxed.assume_init() };
        assert_eq!(
            (got.camera, got.width, got.len, got.trace),
            (1, 640, f.len, f.trace)
        );
        assert_eq!(got.pixels(), f.pixels());
        // a blob list is not a frame; a frame that claims more than it holds is refused
        let blob = encode(&h, &blobs()).unwrap();
        assert!(matches!(
            decode_frame(&blob, &mut back),
            Err(WireError::WrongKind { .. })
        ));
        let mut big = Frame::boxed();
        (big.width, big.height, big.stride, big.len) = (640, 480, 1280, 1280 * 480);
        let mut lie = encode_frame(&h, &big, big.trace, 1).unwrap();
        // the fields say 480 rows; make them say 600
        let meta_len = u32::from_le_bytes(lie[32..36].try_into().unwrap()) as usize;
        let mut meta: FrameMeta = postcard::from_bytes(&lie[36..36 + meta_len]).unwrap();
        meta.height = 600;
        meta.len = 1280 * 600;
        let m = postcard::to_allocvec(&meta).unwrap();
        let mut forged = lie[..32].to_vec();
        forged.extend_from_slice(&(m.len() as u32).to_le_bytes());
        forged.extend_from_slice(&m);
        forged.extend_from_slice(&lie[36 + meta_len..]);
        assert!(matches!(
            decode_frame(&forged, &mut back),
            Err(WireError::Payload(e)) if e.contains("does not fit")
        ));
        // a consistent geometry whose pixels decompress short
        meta.height = 240;
        meta.len = 1280 * 240;
        let m = postcard::to_allocvec(&meta).unwrap();
        let mut short = lie[..32].to_vec();
        short.extend_from_slice(&(m.len() as u32).to_le_bytes());
        short.extend_from_slice(&m);
        short.extend_from_slice(&lie[36 + meta_len..]);
        assert!(decode_frame(&short, &mut back).is_err());
        // every cut of the bytes is refused, never a panic
        for cut in [0, 10, 33, 36, lie.len() / 2, lie.len() - 1] {
            assert!(
                decode_frame(&lie[..cut], &mut back).is_err(),
                "cut at {cut}"
            );
        }
        lie[40] ^= 0xff;
        let _ = decode_frame(&lie, &mut back);
    }
}
