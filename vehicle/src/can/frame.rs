//! A classical CAN 2.0 frame, independent of any transport.

use std::fmt;

/// A classical CAN frame as l2d sends and receives it.
#[derive(Clone, Copy, PartialEq, Eq, Hash, Debug, Default)]
pub struct CanFrame {
    /// The identifier: 11 bits, or 29 bits when `extended`.
    pub id: u32,
    /// A 29-bit (CAN 2.0B) identifier.
    pub extended: bool,
    /// A remote transmission request (no data).
    pub remote: bool,
    /// Data length, 0..=8.
    pub len: u8,
    /// The data; bytes beyond `len` are 0.
    pub data: [u8; 8],
}

impl CanFrame {
    /// A standard (11-bit id) data frame; `data` longer than 8 bytes is cut to 8.
    pub fn new(id: u16, data: &[u8]) -> CanFrame {
        let mut d = [0u8; 8];
        let n = data.len().min(8);
        d[..n].copy_from_slice(&data[..n]);
        CanFrame {
            id: u32::from(id) & 0x7FF,
            extended: false,
            remote: false,
            len: n as u8,
            data: d,
        }
    }

    /// The data bytes (`len` of them).
    pub fn data(&self) -> &[u8] {
        &self.data[..usize::from(self.len.min(8))]
    }
}

/// candump's compact notation: `0A0#1122334455667788`, `12345678#00`, `0A0#R`.
impl fmt::Display for CanFrame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.extended {
            write!(f, "{:08X}#", self.id & 0x1FFF_FFFF)?;
        } else {
            write!(f, "{:03X}#", self.id & 0x7FF)?;
        }
        if self.remote {
            return if self.len > 0 {
                write!(f, "R{}", self.len)
            } else {
                write!(f, "R")
            };
        }
        for b in self.data() {
            write!(f, "{b:02X}")?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn displays_in_candump_notation() {
        let f = CanFrame::new(0x123, &[0x11, 0x22, 0x33, 0x44, 0x55, 0x66, 0x77, 0x88]);
        assert_eq!(f.to_string(), "123#1122334455667788");
        assert_eq!(CanFrame::new(0x0A0, &[]).to_string(), "0A0#");
        let ext = CanFrame {
            id: 0x1234_5678,
            extended: true,
            len: 1,
            ..Default::default()
        };
        assert_eq!(ext.to_string(), "12345678#00");
        let rtr = CanFrame {
            id: 0x90,
            remote: true,
            ..Default::default()
        };
        assert_eq!(rtr.to_string(), "090#R");
    }
}
