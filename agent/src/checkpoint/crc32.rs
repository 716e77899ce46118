//! CRC-32 (IEEE 802.3, the one of zlib, gzip and PNG), slicing-by-8: the checksum of every
//! checkpoint file. Anyone can check a file with `python3 -c "import zlib,sys;
//! print('%08x' % zlib.crc32(open(sys.argv[1],'rb').read()))" FILE`.

const POLY: u32 = 0xEDB8_8320;

const fn tables() -> [[u32; 256]; 8] {
    let mut t = [[0u32; 256]; 8];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u32;
        let mut k = 0;
        while k < 8 {
            c = if c & 1 != 0 { POLY ^ (c >> 1) } else { c >> 1 };
            k += 1;
        }
        t[0][i] = c;
        i += 1;
    }
    let mut i = 0;
    while i < 256 {
        let mut s = 1;
        while s < 8 {
            let prev = t[s - 1][i];
            t[s][i] = (prev >> 8) ^ t[0][(prev & 0xff) as usize];
            s += 1;
        }
        i += 1;
    }
    t
}

static T: [[u32; 256]; 8] = tables();

/// A running CRC-32.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Crc32(u32);

impl Crc32 {
    /// The CRC of nothing.
    pub fn new() -> Self {
        Self(0)
    }

    /// Continue after bytes whose CRC is `value`.
    pub fn resume(value: u32) -> Self {
        Self(value)
    }

    /// Continue over `bytes`.
    pub fn update(&mut self, bytes: &[u8]) {
        let mut c = !self.0;
        let mut chunks = bytes.chunks_exact(8);
        for b in &mut chunks {
            let lo = c ^ u32::from_le_bytes([b[0], b[1], b[2], b[3]]);
            c = T[7][(lo & 0xff) as usize]
                ^ T[6][((lo >> 8) & 0xff) as usize]
                ^ T[5][((lo >> 16) & 0xff) as usize]
                ^ T[4][(lo >> 24) as usize]
                ^ T[3][b[4] as usize]
                ^ T[2][b[5] as usize]
                ^ T[1][b[6] as usize]
                ^ T[0][b[7] as usize];
        }
        for &b in chunks.remainder() {
            c = (c >> 8) ^ T[0][((c ^ u32::from(b)) & 0xff) as usize];
        }
        self.0 = !c;
    }

    /// The checksum so far.
    pub fn value(self) -> u32 {
        self.0
    }
}

/// The CRC-32 of `bytes`.
pub fn crc32(bytes: &[u8]) -> u32 {
    let mut c = Crc32::new();
    c.update(bytes);
    c.value()
}

/// A checksum as written in the manifest: eight lowercase hex digits.
pub fn hex(crc: u32) -> String {
    format!("{crc:08x}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_values_and_incremental_updates() {
        // The CRC-32 check value, and zlib.crc32(b"The quick brown fox jumps over the lazy dog").
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
        let fox = b"The quick brown fox jumps over the lazy dog";
        assert_eq!(crc32(fox), 0x414F_A339);
        assert_eq!(crc32(b""), 0);
        let mut c = Crc32::new();
        c.update(&fox[..5]);
        c.update(&fox[5..17]);
        c.update(&fox[17..]);
        assert_eq!(c.value(), 0x414F_A339);
        let mut c = Crc32::resume(crc32(&fox[..9]));
        c.update(&fox[9..]);
        assert_eq!(c.value(), 0x414F_A339);
        assert_eq!(hex(0xCBF4_3926), "cbf43926");
    }
}
