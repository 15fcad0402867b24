//! The streaming decoder of the byte stream: bytes in one at a time, whole
//! packets out, COBS framing and CRC checked, what was dropped counted.

use super::{Message, WireError, MAX_PAYLOAD};
use cobs::{DecodeResult, DecoderState};

/// What a [`Decoder`] has seen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct DecoderCounters {
    /// Packets decoded and passed on.
    pub packets: u32,
    /// Packets discarded: broken framing, oversized, bad CRC, bad length,
    /// unknown kind.
    pub corrupt: u32,
    /// Bytes discarded with oversized packets.
    pub dropped: u32,
}

/// Streaming packet decoder: feed it any chunks of the byte stream; it
/// calls back once per packet, with the message or why it was discarded.
///
/// # Examples
/// ```
/// use stprim_core::wire::{Decoder, Kind, Message, MAX_PACKET};
/// let mut wire = [0u8; 2 * MAX_PACKET + 3];
/// let n = Message::Hello.encode(&mut wire[3..]).unwrap();
/// wire[..3].copy_from_slice(b"\x17?!"); // garbage before the packet
/// let m = Message::SetThreshold(0.25).encode(&mut wire[3 + n..]).unwrap();
/// let mut dec = Decoder::new();
/// let mut seen = Vec::new();
/// for chunk in wire[..3 + n + m].chunks(5) {
///     dec.feed(chunk, |r| seen.push(r.map(|m| m.kind())));
/// }
/// assert_eq!(seen.len(), 3);
/// assert!(seen[0].is_err()); // the garbage, counted
/// assert_eq!(seen[1..], [Ok(Kind::Hello), Ok(Kind::SetThreshold)]);
/// assert_eq!(dec.counters().corrupt, 1);
/// ```
#[derive(Debug)]
pub struct Decoder {
    state: DecoderState,
    buf: [u8; MAX_PAYLOAD],
    len: usize,
    overflow: bool,
    counters: DecoderCounters,
}

impl Default for Decoder {
    fn default() -> Self {
        Self::new()
    }
}

impl Decoder {
    /// A decoder waiting for a packet.
    pub const fn new() -> Self {
        Decoder {
            state: DecoderState::Idle,
            buf: [0; MAX_PAYLOAD],
            len: 0,
            overflow: false,
            counters: DecoderCounters {
                packets: 0,
                corrupt: 0,
                dropped: 0,
            },
        }
    }

    /// What it has seen.
    pub fn counters(&self) -> DecoderCounters {
        self.counters
    }

    /// Forgets the counters (the packet in progress is kept).
    pub fn reset_counters(&mut self) {
        self.counters = DecoderCounters::default();
    }

    /// Feeds bytes; `on_packet` is called for every packet completed in
    /// them, in order.
    pub fn feed(
        &mut self,
        bytes: &[u8],
        mut on_packet: impl FnMut(Result<Message<'_>, WireError>),
    ) {
        for &b in bytes {
            match self.state.feed(b) {
                Ok(DecodeResult::NoData) => {}
                Ok(DecodeResult::DataStart) => {
                    self.len = 0;
                    self.overflow = false;
                }
                Ok(DecodeResult::DataContinue(v)) => {
                    if let Some(slot) = self.buf.get_mut(self.len) {
                        *slot = v;
                        self.len += 1;
                    } else {
                        self.overflow = true;
                        self.counters.dropped += 1;
                    }
                }
                Ok(DecodeResult::DataComplete) => {
                    let result = if self.overflow {
                        Err(WireError::Oversized)
                    } else {
                        Message::parse(&self.buf[..self.len])
                    };
                    match result {
                        Ok(_) => self.counters.packets += 1,
                        Err(_) => self.counters.corrupt += 1,
                    }
                    on_packet(result);
                }
                Err(_) => {
                    self.counters.corrupt += 1;
                    on_packet(Err(WireError::Framing));
                }
            }
        }
    }
}
