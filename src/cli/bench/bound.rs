//! The lower bound of a commissioning run on a CAN bus: whatever the scheduling, it
//! cannot be faster than (a) all its frames back to back at the bit rate, nor (b) the
//! longest chain of SDO round trips to one drive (a drive's SDO server takes one request
//! at a time), each round trip costing its request and its response on the wire (SDO
//! frames are always 8 bytes) plus the drive's reaction time.

use crate::canopen::frame::frame_bits;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bound {
    /// (a): every frame's bits (worst-case stuffing) at the bit rate.
    pub bus_seconds: f64,
    /// (b): the longest per-drive chain of round trips.
    pub chain_seconds: f64,
}

impl Bound {
    pub fn seconds(&self) -> f64 {
        self.bus_seconds.max(self.chain_seconds)
    }
}

/// `total_bits`: of every frame of the run; `round_trips`: SDO requests per drive.
pub fn bound(total_bits: u64, bitrate: u32, round_trips: &[u64], drive_latency_s: f64) -> Bound {
    let rate = f64::from(bitrate);
    let sdo_frame = f64::from(frame_bits(8)) / rate;
    let longest = round_trips.iter().copied().max().unwrap_or(0) as f64;
    Bound { bus_seconds: total_bits as f64 / rate, chain_seconds: longest * (2.0 * sdo_frame + drive_latency_s) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn by_hand() {
        // 4 drives, 1 Mbit/s, 500 us reaction. 400 SDO frames (8 bytes: 135 bits) and 10
        // NMT frames (2 bytes: 47 + 16 + (34 + 16 - 1) / 4 = 75 bits): 54,750 bits, so
        // (a) = 54.75 ms. The longest chain: 60 round trips x (2 x 135 us + 500 us) =
        // 60 x 770 us = 46.2 ms. The bound is (a).
        assert_eq!(frame_bits(2), 75);
        let b = bound(400 * 135 + 10 * 75, 1_000_000, &[50, 60, 45, 45], 500e-6);
        assert!((b.bus_seconds - 0.054_75).abs() < 1e-12, "{b:?}");
        assert!((b.chain_seconds - 0.046_2).abs() < 1e-12, "{b:?}");
        assert_eq!(b.seconds(), b.bus_seconds);
        // One drive alone: the chain bounds it. 60 x 770 us = 46.2 ms > 60 x 2 x 135 us.
        let b = bound(120 * 135, 1_000_000, &[60], 500e-6);
        assert!((b.seconds() - 0.046_2).abs() < 1e-12, "{b:?}");
        assert!(bound(0, 125_000, &[], 0.0).seconds() == 0.0);
    }
}
