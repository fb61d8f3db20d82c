//! A JPEG decoder for the common file: sequential Huffman (baseline or extended), 8-bit,
//! grey or three components in one interleaved scan, restart intervals allowed, the chroma
//! at full resolution or halved across, down or both (4:4:4, 4:2:2, 4:4:0, 4:2:0). It gives
//! the luma, or the RGB. Everything else (progressive, arithmetic, 12-bit, CMYK, a scan per
//! component, other sampling factors, corrupt or truncated data) is left to zune-jpeg
//! ([`Skip`]), which also keeps the last word on every error message.
//!
//! Why a decoder of our own: entropy decoding was a large share of the whole process's CPU
//! on a dual bracketing, and most frames are only read for their luma. Three things make
//! this one faster than zune-jpeg's byte-at-a-time bit reader (docs/performance.md#decoding):
//!
//! - The scan's entropy-coded data is first copied without its stuffed zero bytes, split at
//!   the restart markers (one `memchr` pass). The bit reader then refills 56 bits at a time
//!   with one unaligned big-endian load and no per-byte test ("variant 4" of F. Giesen's
//!   "Reading bits in far too many ways"), and two AC symbols share a refill.
//! - One table read gives a whole AC coefficient (run, value, length) when its code and
//!   value bits fit in 10 bits, and the next one too when it fits in the bits left (fewer
//!   reads than coefficients); an end of block or a run of zeros takes the same path.
//!   (Tables of 9 or 11 bits, whole DC differences, and a several-coefficient table for the
//!   chroma blocks that are only read past were no faster: docs/performance.md#decoding.)
//! - For the luma alone, the chroma blocks are only walked through (their symbols decoded,
//!   never stored, dequantised or transformed).
//!
//! The inverse DCT is zune-jpeg's integer transform (stb_image's, after the IJG's islow),
//! column-wise on eight lanes in both passes (AVX2 intrinsics where the CPU has them); the
//! chroma upsampling is zune-jpeg's ([`Upsampled`]) and the colour conversion its
//! fixed-point BT.601: the output is zune-jpeg's byte for byte. Tests compare the two on
//! every sampling, restart interval, odd size and quality, on libjpeg-turbo's files, and on
//! the real stacks in `shared/data`; `tests/differential_fuzz.rs` compares them on mutated
//! files (docs/fuzzing.md).
//!
//! Damaged data is not decoded here but named ([`Skip::Corrupt`]): a code out of the tables,
//! AC coefficients past the end of a block, data left over past a restart interval's last
//! MCU or the scan's, a marker inside the scan data, restart markers out of order, a scan cut
//! short. zune-jpeg then decodes the file as well as it can, and the damage is reported with
//! the frame ([`crate::decode::DecodedFrame`]).

/// Why a file was left to the general decoder.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Skip {
    /// A feature this decoder does not handle.
    Unsupported(&'static str),
    /// Damaged data, and what is wrong: the general decoder decodes it where it can (and the
    /// frame is reported as decoded with errors), else says why not.
    Corrupt(&'static str),
}

/// A decoded image: `width`×`height` pixels of `channels` bytes (1: the luma, or a grey
/// image's grey; 3: RGB), row by row.
#[derive(Debug)]
pub(crate) struct Decoded {
    pub width: usize,
    pub height: usize,
    pub channels: usize,
    pub pixels: Vec<u8>,
    /// With RGB `pixels`: the file's own luma (its Y component, `width`×`height` bytes), the
    /// same bytes as [`decode_luma`] gives.
    pub luma: Option<Vec<u8>>,
}

/// Bits of a code looked up in one table read.
const FAST_BITS: u32 = 10;
const FAST_SIZE: usize = 1 << FAST_BITS;

/// The zeros an end of block skips: past any position in the block, and past where a run
/// of zeros or a coefficient that overruns the block can end ([`OVERRUN`]), so that the
/// position a block ends at tells the two apart.
const END_OF_BLOCK: u32 = 80;

/// Positions past the block that a coefficient or a run of 16 zeros overrunning it (corrupt
/// data) leaves the decoder at: after position 63 plus a run of at most 15.
const OVERRUN: std::ops::RangeInclusive<usize> = 65..=64 + 15;

/// The positions a block's decode can store into: the block's 64 and those past it, up to an
/// end of block after its last coefficient.
const PAST: usize = 64 + END_OF_BLOCK as usize;

// An end of block, after at least the DC, ends past every overrun.
const _: () = assert!(1 + END_OF_BLOCK as usize + 1 > *OVERRUN.end());

/// A quantisation table in zigzag order, zeros past the block.
type Quant = [i32; PAST];

/// The zeros an AC symbol of size 0 skips: 15 before the zero it stores for a run of 16
/// (run 15), past the block for an end of block (any other run).
#[inline(always)]
fn zero_run_skip(run: u32) -> u32 {
    if run == 15 {
        15
    } else {
        END_OF_BLOCK
    }
}

/// [`UNZIGZAG`] extended past the block: positions 64.. (an end of block, a run of zeros
/// past the end) store into the scratch slot 64.
const UNZIGZAG_PAST: [u8; PAST] = {
    let mut t = [64u8; PAST];
    let mut k = 0;
    while k < 64 {
        t[k] = UNZIGZAG[k];
        k += 1;
    }
    t
};

/// Natural (row-major) index of the k-th coefficient in zigzag order.
const UNZIGZAG: [u8; 64] = [
    0, 1, 8, 16, 9, 2, 3, 10, 17, 24, 32, 25, 18, 11, 4, 5, 12, 19, 26, 33, 40, 48, 41, 34, 27, 20,
    13, 6, 7, 14, 21, 28, 35, 42, 49, 56, 57, 50, 43, 36, 29, 22, 15, 23, 30, 37, 44, 51, 58, 59,
    52, 45, 38, 31, 39, 46, 53, 60, 61, 54, 47, 55, 62, 63,
];

/// A Huffman table, canonical codes decoded by lookup.
struct Huffman {
    /// The next FAST_BITS bits → (code length << 8) | symbol; 0 where the code is longer.
    fast: Box<[u16; FAST_SIZE]>,
    /// For an AC table, the next FAST_BITS bits → the whole coefficients they hold, one or
    /// two ([`pack_pair`]); 0 where not even the first one fits. An end of block skips
    /// [`END_OF_BLOCK`] and a run of 16 zeros stores a zero 15 on, so that the decode loop
    /// has one path. (A DC code is looked up in `fast`, then its value bits read: a table
    /// of whole DC differences measured no faster.)
    whole: Box<[u64; FAST_SIZE]>,
    /// Per code length l (1..=16): one past the largest code of that length, left-justified
    /// to 16 bits; index 17 is a sentinel.
    maxcode: [u32; 18],
    /// Per length: index in `symbols` of its first code minus that code.
    delta: [i32; 17],
    symbols: [u8; 256],
    count: usize,
}

/// The value of `size` JPEG magnitude bits `v` (size ≥ 1): negative when the top bit is 0.
#[inline(always)]
fn extend(v: i32, size: u32) -> i32 {
    v - ((((v >> (size - 1)) & 1) ^ 1) * ((1 << size) - 1))
}

/// The packing of [`Huffman::whole`]'s entries, one u64: bits 0..8 the bits the entry's
/// coefficients take, 8..16 those the first one takes, 16..24 and 24..32 the zeros each
/// skips, 32..48 and 48..64 their values (i16). Without a second coefficient its length,
/// skip and value are 0. From (zeros skipped, value, bits) of the first coefficient and
/// maybe a second.
fn pack_pair(first: (u32, i32, u32), second: Option<(u32, i32, u32)>) -> u64 {
    let (s2, v2, l2) = second.unwrap_or((0, 0, 0));
    let (s1, v1, l1) = first;
    (l1 + l2) as u64
        | (l1 as u64) << 8
        | (s1 as u64) << 16
        | (s2 as u64) << 24
        | (v1 as i16 as u16 as u64) << 32
        | (v2 as i16 as u16 as u64) << 48
}

impl Huffman {
    /// From a DHT table's 16 code counts and its symbols, an AC table's (`ac`) or a DC one's.
    fn new(counts: &[u8; 16], symbols: &[u8], ac: bool) -> Result<Self, Skip> {
        let total: usize = counts.iter().map(|&c| c as usize).sum();
        if total > 256 || total != symbols.len() {
            return Err(Skip::Corrupt("Huffman table size"));
        }
        let mut t = Huffman {
            fast: Box::new([0; FAST_SIZE]),
            whole: Box::new([0; FAST_SIZE]),
            maxcode: [0; 18],
            delta: [0; 17],
            symbols: [0; 256],
            count: total,
        };
        t.symbols[..total].copy_from_slice(symbols);
        let (mut code, mut k) = (0u32, 0usize);
        for l in 1..=16u32 {
            t.delta[l as usize] = k as i32 - code as i32;
            for _ in 0..counts[l as usize - 1] {
                if code >= 1 << l {
                    return Err(Skip::Corrupt("Huffman table overfull"));
                }
                if l <= FAST_BITS {
                    let shift = FAST_BITS - l;
                    for j in 0..1u32 << shift {
                        t.fast[((code << shift) | j) as usize] =
                            ((l << 8) | symbols[k] as u32) as u16;
                    }
                }
                code += 1;
                k += 1;
            }
            // No code of all ones (zune-jpeg and libjpeg refuse such a table too).
            if counts[l as usize - 1] > 0 && code >= 1 << l {
                return Err(Skip::Corrupt("Huffman table overfull"));
            }
            t.maxcode[l as usize] = code << (16 - l);
            code <<= 1;
        }
        t.maxcode[17] = u32::MAX;
        if !ac {
            return Ok(t);
        }
        // Whole coefficients: a code, then its value bits, within FAST_BITS; and the end of
        // block (a skip to past the block) and the run of 16 zeros (a zero stored 15 on).
        let mut single = [None; FAST_SIZE];
        for (i, &f) in t.fast.iter().enumerate() {
            if f == 0 {
                continue;
            }
            let (len, sym) = ((f >> 8) as u32, (f & 0xFF) as u32);
            let (run, size) = (sym >> 4, sym & 15);
            single[i] = match size {
                0 => Some((zero_run_skip(run), 0, len)),
                _ if len + size <= FAST_BITS => {
                    let bits = ((i as u32) >> (FAST_BITS - len - size)) & ((1 << size) - 1);
                    Some((run, extend(bits as i32, size), len + size))
                }
                _ => None,
            };
        }
        // A second one where the bits left after the first hold it whole (never after an
        // end of block: what follows it is the next block's).
        for i in 0..FAST_SIZE {
            let Some(first) = single[i] else { continue };
            let second = (first.0 != END_OF_BLOCK && first.2 < FAST_BITS)
                .then(|| single[(i << first.2) & (FAST_SIZE - 1)])
                .flatten()
                .filter(|s| s.2 <= FAST_BITS - first.2);
            t.whole[i] = pack_pair(first, second);
        }
        Ok(t)
    }
}

/// MSB-first bit reader over unstuffed entropy-coded data followed by at least 8 bytes of
/// padding: refills to 56..=63 bits with one 8-byte load.
struct Bits<'a> {
    data: &'a [u8],
    /// The next byte not yet in `buf`.
    pos: usize,
    /// The top `count` bits are the stream's next bits; the rest are zero.
    buf: u64,
    count: u32,
    /// Whether a refill ran past the data (then it reads zeros).
    overrun: bool,
}

impl<'a> Bits<'a> {
    fn new(data: &'a [u8]) -> Self {
        Bits {
            data,
            pos: 0,
            buf: 0,
            count: 0,
            overrun: false,
        }
    }

    /// Bits read from the data so far.
    fn consumed_bits(&self) -> usize {
        8 * self.pos - self.count as usize
    }
}

/// A block's DC and AC coefficients: stored dequantised into `block` (natural order) when
/// `STORE`, else only read past; `q` is the quantisation table in zigzag order (a zero past
/// the block). Returns whether an AC coefficient was stored. The reader's state lives in
/// locals for the block (the compiler keeps them in registers).
#[inline(always)]
fn decode_block<const STORE: bool>(
    r: &mut Bits,
    dc: &Huffman,
    ac: &Huffman,
    q: &Quant,
    pred: &mut i32,
    block: &mut [i32; 65],
) -> Result<bool, Skip> {
    let data = r.data;
    let (mut buf, mut count, mut pos) = (r.buf, r.count, r.pos);
    let mut overrun = false;
    macro_rules! refill {
        () => {
            match data.get(pos..pos + 8) {
                Some(b) => {
                    buf |= u64::from_be_bytes(b.try_into().unwrap()) >> count;
                    pos += ((63 - count) >> 3) as usize;
                }
                None => overrun = true,
            }
            count |= 56;
        };
    }
    macro_rules! peek {
        ($n:expr) => {
            (buf >> (64 - $n)) as u32
        };
    }
    macro_rules! consume {
        ($n:expr) => {
            buf <<= $n;
            count -= $n;
        };
    }
    macro_rules! symbol {
        ($h:expr) => {{
            let f = $h.fast[peek!(FAST_BITS) as usize];
            if f != 0 {
                consume!((f >> 8) as u32);
                (f & 0xFF) as u32
            } else {
                let (sym, len) = long_code($h, peek!(16))?;
                consume!(len);
                sym
            }
        }};
    }
    refill!();
    let s = symbol!(dc);
    if s > 11 {
        return Err(Skip::Corrupt("DC size"));
    }
    if s > 0 {
        let v = extend(peek!(s) as i32, s);
        consume!(s);
        *pred = pred.wrapping_add(v);
    }
    if STORE {
        block[0] = pred.wrapping_mul(q[0]);
    }
    let mut any = 0i32;
    let mut k = 1usize;
    // The coefficient `value` after `skip` zeros (any k past the block stores into the
    // scratch slot; the dequantisation's load does not wait on the position's).
    macro_rules! put {
        ($skip:expr, $value:expr) => {
            k += $skip;
            if STORE {
                let value: i32 = $value;
                block[UNZIGZAG_PAST[k] as usize] = value.wrapping_mul(q[k]);
                any |= value;
            }
        };
    }
    // One or two AC coefficients from one table read, else one AC symbol and its value
    // bits: at most 26 bits (a 16-bit code, 10 value bits), so two steps fit in one refill,
    // and the first one in what the DC left (at most 27 taken).
    macro_rules! ac_step {
        () => {
            let e = ac.whole[peek!(FAST_BITS) as usize];
            if e != 0 {
                let (b0, c0) = (buf, count);
                consume!((e & 0xFF) as u32);
                put!(((e >> 16) & 0xFF) as usize, (e >> 32) as i16 as i32);
                k += 1;
                if k >= 64 {
                    // The block ended at the first coefficient: only its bits are taken.
                    let l1 = ((e >> 8) & 0xFF) as u32;
                    buf = b0 << l1;
                    count = c0 - l1;
                    break;
                }
                // Without a second coefficient: a zero stored where the next one will go.
                put!(((e >> 24) & 0xFF) as usize, (e >> 48) as i16 as i32);
                k += ((e & 0xFF) != ((e >> 8) & 0xFF)) as usize;
            } else {
                let sym = symbol!(ac);
                let (run, size) = (sym >> 4, sym & 15);
                let (skip, value) = match size {
                    0 => (zero_run_skip(run) as usize, 0),
                    11.. => return Err(Skip::Corrupt("AC size")),
                    _ => {
                        let v = extend(peek!(size) as i32, size);
                        consume!(size);
                        (run as usize, v)
                    }
                };
                put!(skip, value);
                k += 1;
            }
            if k >= 64 {
                break;
            }
        };
    }
    loop {
        ac_step!();
        refill!();
        ac_step!();
    }
    if OVERRUN.contains(&k) {
        return Err(Skip::Corrupt("AC coefficients past the end of a block"));
    }
    r.buf = buf;
    r.count = count;
    r.pos = pos;
    r.overrun |= overrun;
    Ok(any != 0)
}

/// A code longer than FAST_BITS from the next 16 bits: its symbol and length.
#[cold]
fn long_code(h: &Huffman, c: u32) -> Result<(u32, u32), Skip> {
    let mut l = FAST_BITS as usize + 1;
    while l <= 16 && c >= h.maxcode[l] {
        l += 1;
    }
    if l > 16 {
        return Err(Skip::Corrupt("bad Huffman code"));
    }
    let i = (c >> (16 - l)) as i32 + h.delta[l];
    if i < 0 || i as usize >= h.count {
        return Err(Skip::Corrupt("bad Huffman code"));
    }
    Ok((h.symbols[i as usize] as u32, l as u32))
}

/// Rounding and level shift of the second pass: 0.5 at the final scale, plus 128 (the
/// first pass keeps 2 extra bits, the constants 12, the two passes' √8 each 1.5).
const PASS2_BIAS: i32 = 512 + 65536 + (128 << 17);

/// One 1-D pass of the integer IDCT, one lane per column: row r of `v` holds frequency r of
/// eight columns, row y of the result their sample y, `bias` added and shifted by `shift`.
/// (zune-jpeg's and stb_image's fixed-point constants, 12 fractional bits.)
#[inline(always)]
fn idct_pass(v: &[[i32; 8]; 8], bias: i32, shift: u32) -> [[i32; 8]; 8] {
    let mut out = [[0i32; 8]; 8];
    for c in 0..8 {
        let (p2, p3) = (v[2][c], v[6][c]);
        let p1 = p2.wrapping_add(p3).wrapping_mul(2217);
        let t2 = p1.wrapping_add(p3.wrapping_mul(-7567));
        let t3 = p1.wrapping_add(p2.wrapping_mul(3135));
        let t0 = v[0][c].wrapping_add(v[4][c]) << 12;
        let t1 = v[0][c].wrapping_sub(v[4][c]) << 12;
        let x0 = t0.wrapping_add(t3).wrapping_add(bias);
        let x3 = t0.wrapping_sub(t3).wrapping_add(bias);
        let x1 = t1.wrapping_add(t2).wrapping_add(bias);
        let x2 = t1.wrapping_sub(t2).wrapping_add(bias);
        let (o0, o1, o2, o3) = (v[7][c], v[5][c], v[3][c], v[1][c]);
        let q3 = o0.wrapping_add(o2);
        let q4 = o1.wrapping_add(o3);
        let q1 = o0.wrapping_add(o3);
        let q2 = o1.wrapping_add(o2);
        let q5 = q3.wrapping_add(q4).wrapping_mul(4816);
        let q1 = q5.wrapping_add(q1.wrapping_mul(-3685));
        let q2 = q5.wrapping_add(q2.wrapping_mul(-10497));
        let q3 = q3.wrapping_mul(-8034);
        let q4 = q4.wrapping_mul(-1597);
        let e3 = o3.wrapping_mul(6149).wrapping_add(q1.wrapping_add(q4));
        let e2 = o2.wrapping_mul(12586).wrapping_add(q2.wrapping_add(q3));
        let e1 = o1.wrapping_mul(8410).wrapping_add(q2.wrapping_add(q4));
        let e0 = o0.wrapping_mul(1223).wrapping_add(q1.wrapping_add(q3));
        out[0][c] = x0.wrapping_add(e3) >> shift;
        out[1][c] = x1.wrapping_add(e2) >> shift;
        out[2][c] = x2.wrapping_add(e1) >> shift;
        out[3][c] = x3.wrapping_add(e0) >> shift;
        out[4][c] = x3.wrapping_sub(e0) >> shift;
        out[5][c] = x2.wrapping_sub(e1) >> shift;
        out[6][c] = x1.wrapping_sub(e2) >> shift;
        out[7][c] = x0.wrapping_sub(e3) >> shift;
    }
    out
}

#[inline(always)]
fn transpose(m: &[[i32; 8]; 8]) -> [[i32; 8]; 8] {
    let mut t = [[0i32; 8]; 8];
    for (y, row) in m.iter().enumerate() {
        for (x, &v) in row.iter().enumerate() {
            t[x][y] = v;
        }
    }
    t
}

/// The 8×8 samples of dequantised `block` into `out` (row stride `stride`); `ac` false: its
/// AC coefficients are all zero.
#[inline(always)]
fn idct_block(block: &[i32; 65], ac: bool, out: &mut [u8], stride: usize) {
    if !ac {
        let v = (block[0].wrapping_add(4 + 1024) >> 3).clamp(0, 255) as u8;
        for y in 0..8 {
            out[y * stride..y * stride + 8].fill(v);
        }
        return;
    }
    let mut v = [[0i32; 8]; 8];
    for (r, row) in v.iter_mut().enumerate() {
        row.copy_from_slice(&block[8 * r..8 * r + 8]);
    }
    // Columns, then (transposed) rows; the result is transposed back.
    let cols = idct_pass(&v, 512, 10);
    let rows = idct_pass(&transpose(&cols), PASS2_BIAS, 17);
    let px = transpose(&rows);
    for (y, row) in px.iter().enumerate() {
        let o = &mut out[y * stride..y * stride + 8];
        for x in 0..8 {
            o[x] = row[x].clamp(0, 255) as u8;
        }
    }
}

/// [`idct_block`] of a block with AC coefficients, with AVX2 intrinsics: the same
/// operations on the same lanes ([`idct_pass`]), the transposes by unpacks and lane swaps,
/// the clamp by saturating packs (i32 → i16 → u8 clamps to 0..=255 as `clamp` does).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn idct_block_avx2(block: &[i32; 65], out: &mut [u8], stride: usize) {
    use std::arch::x86_64::*;
    assert!(out.len() >= 7 * stride + 8);
    #[inline(always)]
    unsafe fn pass<const SHIFT: i32>(v: [__m256i; 8], bias: i32) -> [__m256i; 8] {
        let k = _mm256_set1_epi32;
        let (add, sub, mul) = (_mm256_add_epi32, _mm256_sub_epi32, _mm256_mullo_epi32);
        let bias = k(bias);
        let p1 = mul(add(v[2], v[6]), k(2217));
        let t2 = add(p1, mul(v[6], k(-7567)));
        let t3 = add(p1, mul(v[2], k(3135)));
        let t0 = _mm256_slli_epi32::<12>(add(v[0], v[4]));
        let t1 = _mm256_slli_epi32::<12>(sub(v[0], v[4]));
        let x0 = add(add(t0, t3), bias);
        let x3 = add(sub(t0, t3), bias);
        let x1 = add(add(t1, t2), bias);
        let x2 = add(sub(t1, t2), bias);
        let (o0, o1, o2, o3) = (v[7], v[5], v[3], v[1]);
        let q3 = add(o0, o2);
        let q4 = add(o1, o3);
        let q1 = add(o0, o3);
        let q2 = add(o1, o2);
        let q5 = mul(add(q3, q4), k(4816));
        let q1 = add(q5, mul(q1, k(-3685)));
        let q2 = add(q5, mul(q2, k(-10497)));
        let q3 = mul(q3, k(-8034));
        let q4 = mul(q4, k(-1597));
        let e3 = add(mul(o3, k(6149)), add(q1, q4));
        let e2 = add(mul(o2, k(12586)), add(q2, q3));
        let e1 = add(mul(o1, k(8410)), add(q2, q4));
        let e0 = add(mul(o0, k(1223)), add(q1, q3));
        let sh = |a| _mm256_srai_epi32::<SHIFT>(a);
        [
            sh(add(x0, e3)),
            sh(add(x1, e2)),
            sh(add(x2, e1)),
            sh(add(x3, e0)),
            sh(sub(x3, e0)),
            sh(sub(x2, e1)),
            sh(sub(x1, e2)),
            sh(sub(x0, e3)),
        ]
    }
    #[inline(always)]
    unsafe fn transpose(r: [__m256i; 8]) -> [__m256i; 8] {
        let t = [
            _mm256_unpacklo_epi32(r[0], r[1]),
            _mm256_unpackhi_epi32(r[0], r[1]),
            _mm256_unpacklo_epi32(r[2], r[3]),
            _mm256_unpackhi_epi32(r[2], r[3]),
            _mm256_unpacklo_epi32(r[4], r[5]),
            _mm256_unpackhi_epi32(r[4], r[5]),
            _mm256_unpacklo_epi32(r[6], r[7]),
            _mm256_unpackhi_epi32(r[6], r[7]),
        ];
        let u = [
            _mm256_unpacklo_epi64(t[0], t[2]),
            _mm256_unpackhi_epi64(t[0], t[2]),
            _mm256_unpacklo_epi64(t[1], t[3]),
            _mm256_unpackhi_epi64(t[1], t[3]),
            _mm256_unpacklo_epi64(t[4], t[6]),
            _mm256_unpackhi_epi64(t[4], t[6]),
            _mm256_unpacklo_epi64(t[5], t[7]),
            _mm256_unpackhi_epi64(t[5], t[7]),
        ];
        [
            _mm256_permute2x128_si256::<0x20>(u[0], u[4]),
            _mm256_permute2x128_si256::<0x20>(u[1], u[5]),
            _mm256_permute2x128_si256::<0x20>(u[2], u[6]),
            _mm256_permute2x128_si256::<0x20>(u[3], u[7]),
            _mm256_permute2x128_si256::<0x31>(u[0], u[4]),
            _mm256_permute2x128_si256::<0x31>(u[1], u[5]),
            _mm256_permute2x128_si256::<0x31>(u[2], u[6]),
            _mm256_permute2x128_si256::<0x31>(u[3], u[7]),
        ]
    }
    let ld = |r: usize| _mm256_loadu_si256(block.as_ptr().add(8 * r) as *const __m256i);
    let v = [ld(0), ld(1), ld(2), ld(3), ld(4), ld(5), ld(6), ld(7)];
    let cols = pass::<10>(v, 512);
    let px = transpose(pass::<17>(transpose(cols), PASS2_BIAS));
    // Rows 4g..4g + 4 as bytes: per 128-bit lane, four rows' first (then last) four pixels;
    // the permute puts each row's eight together.
    let order = _mm256_setr_epi32(0, 4, 1, 5, 2, 6, 3, 7);
    for g in 0..2 {
        let a = _mm256_packs_epi32(px[4 * g], px[4 * g + 1]);
        let b = _mm256_packs_epi32(px[4 * g + 2], px[4 * g + 3]);
        let bytes = _mm256_permutevar8x32_epi32(_mm256_packus_epi16(a, b), order);
        let lo = _mm256_castsi256_si128(bytes);
        let hi = _mm256_extracti128_si256::<1>(bytes);
        let p = out.as_mut_ptr().add(4 * g * stride);
        _mm_storel_epi64(p as *mut __m128i, lo);
        _mm_storel_epi64(p.add(stride) as *mut __m128i, _mm_unpackhi_epi64(lo, lo));
        _mm_storel_epi64(p.add(2 * stride) as *mut __m128i, hi);
        _mm_storel_epi64(
            p.add(3 * stride) as *mut __m128i,
            _mm_unpackhi_epi64(hi, hi),
        );
    }
}

/// A row of YCbCr to RGB, as zune-jpeg converts it (BT.601 full range, 14-bit fixed point,
/// rounded by 0.4999, clamped), so that the same file gives the same colours either way.
#[inline(always)]
fn ycbcr_row(y: &[u8], cb: &[u8], cr: &[u8], out: &mut [u8]) {
    const RND: i32 = (1 << 13) - 1;
    for (((&y, &cb), &cr), px) in y.iter().zip(cb).zip(cr).zip(out.chunks_exact_mut(3)) {
        let (y0, cb, cr) = (y as i32 * 16384 + RND, cb as i32 - 128, cr as i32 - 128);
        px[0] = ((y0 + cr * 22970) >> 14).clamp(0, 255) as u8;
        px[1] = ((y0 - cr * 11700 - cb * 5638) >> 14).clamp(0, 255) as u8;
        px[2] = ((y0 + cb * 29032) >> 14).clamp(0, 255) as u8;
    }
}

/// A chroma row brought to the luma's sampling, as zune-jpeg upsamples ("fancy", the IJG's
/// triangle filter): down, each output row ¾ its chroma row and ¼ the row above (for the
/// upper one) or below (the lower one), the plane's edge rows their own neighbours; across,
/// each output pixel ¾ its chroma pixel and ¼ the left or right one, rounded, the first and
/// last pixels their chroma pixel's (and the second last zune-jpeg's ¾ of the second last
/// chroma pixel and ¼ of the last). Rounded after each direction, on the padded row.
struct Upsampled {
    down: Vec<u8>,
    across: [Vec<u8>; 2],
}

impl Upsampled {
    fn new(width: usize) -> Self {
        Upsampled {
            down: vec![0; width],
            across: [vec![0; width], vec![0; width]],
        }
    }
}

/// `row` blended ¾ : ¼ with `near` into `out`.
#[inline(always)]
fn blend_down(row: &[u8], near: &[u8], out: &mut [u8]) {
    for ((o, &c), &n) in out.iter_mut().zip(row).zip(near) {
        *o = ((3 * c as u16 + n as u16 + 2) >> 2) as u8;
    }
}

/// `row` (n ≥ 2 pixels) upsampled twice across into `out` (2n pixels).
#[inline(always)]
fn double_across(row: &[u8], out: &mut [u8]) {
    let n = row.len();
    let t = |a: u8, b: u8| ((3 * a as u16 + b as u16 + 2) >> 2) as u8;
    out[0] = row[0];
    out[1] = t(row[0], row[1]);
    for i in 1..n - 1 {
        out[2 * i] = t(row[i], row[i - 1]);
        out[2 * i + 1] = t(row[i], row[i + 1]);
    }
    out[2 * n - 2] = t(row[n - 2], row[n - 1]);
    out[2 * n - 1] = row[n - 1];
}

/// The image rows of MCU row `my` from its bands (luma, Cb, Cr; each `geometry` = (row
/// stride, rows)), the chroma rows `above` (the previous band's last) and `below` (the next
/// band's first) where the chroma is halved down, into RGB `pixels`, and the luma rows into
/// `luma_out` (`w` bytes a row).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn write_colour_band(
    bands: &[Vec<u8>],
    above: Option<&Vec<Vec<u8>>>,
    below: Option<&Vec<Vec<u8>>>,
    geometry: &[(usize, usize)],
    mh: usize,
    my: usize,
    (w, h): (usize, usize),
    up: &mut Upsampled,
    pixels: &mut [u8],
    luma_out: &mut [u8],
) {
    let (ys, _) = geometry[0];
    let (cs, crows) = geometry[1];
    let (fh, fv) = (ys / cs, mh / crows);
    for dy in 0..mh.min(h - my * mh) {
        let y = my * mh + dy;
        let out = &mut pixels[3 * w * y..3 * w * (y + 1)];
        let luma = &bands[0][dy * ys..][..w];
        luma_out[w * y..w * (y + 1)].copy_from_slice(luma);
        let ci = dy / fv;
        if (fh, fv) == (1, 1) {
            let row = |c: usize| &bands[c][ci * cs..][..w];
            ycbcr_row(luma, row(1), row(2), out);
            continue;
        }
        let Upsampled { down, across } = &mut *up;
        for (c, wide) in across.iter_mut().enumerate() {
            let band = &bands[1 + c];
            let row = &band[ci * cs..(ci + 1) * cs];
            let v: &[u8] = if fv == 2 {
                let near = if dy % 2 == 0 {
                    match (ci, above) {
                        (0, Some(a)) => &a[1 + c][..],
                        (0, None) => row,
                        _ => &band[(ci - 1) * cs..ci * cs],
                    }
                } else {
                    match (ci + 1 == crows, below) {
                        (true, Some(b)) => &b[1 + c][..cs],
                        (true, None) => row,
                        _ => &band[(ci + 1) * cs..(ci + 2) * cs],
                    }
                };
                blend_down(row, near, &mut down[..cs]);
                &down[..cs]
            } else {
                row
            };
            if fh == 2 {
                double_across(v, &mut wide[..2 * cs]);
            } else {
                wide[..w].copy_from_slice(&v[..w]);
            }
        }
        ycbcr_row(luma, &across[0][..w], &across[1][..w], out);
    }
}

/// A frame component.
#[derive(Clone, Copy, Debug)]
struct Component {
    id: u8,
    h: usize,
    v: usize,
    tq: usize,
}

/// What the scan decode needs, once the headers are read.
struct Scan<'a> {
    width: usize,
    height: usize,
    /// Per scan component: its frame component's index, its DC and AC tables.
    comps: Vec<(usize, &'a Huffman, &'a Huffman)>,
    frame: Vec<Component>,
    /// Per frame component, its table in zigzag order (zeros past the block).
    quant: Vec<Quant>,
    /// Whether the chroma is decoded too, into RGB (three components).
    colour: bool,
    restart: usize,
    /// Whether the frame header's height is the scan's own (else a caller lowered it to
    /// decode the first rows only, and the data goes on past them).
    whole: bool,
}

fn be16(b: &[u8]) -> usize {
    u16::from_be_bytes([b[0], b[1]]) as usize
}

/// The luma of a JPEG held in `data`, or why it is left to the general decoder.
#[cfg(test)]
pub(crate) fn decode_luma(data: &[u8]) -> Result<Decoded, Skip> {
    decode_with(data, false, true, true)
}

/// The RGB of a JPEG held in `data` (a grey JPEG: its grey, one channel), or why it is left
/// to the general decoder.
#[cfg(test)]
pub(crate) fn decode_rgb(data: &[u8]) -> Result<Decoded, Skip> {
    decode_with(data, true, true, true)
}

/// The luma of a JPEG held in `data`, or (`colour`) its RGB (a grey JPEG: its grey, one
/// channel), or why it is left to the general decoder. `whole`: the frame header's height is
/// the file's own, so that the scan must end where its last MCU does (data left over there
/// is corrupt); else a caller lowered it to decode the first rows, and the rest of the scan
/// is not read.
pub(crate) fn decode(data: &[u8], colour: bool, whole: bool) -> Result<Decoded, Skip> {
    decode_with(data, colour, whole, true)
}

/// [`decode`], with the AVX2 build where the CPU has it when `avx2`: reads the header
/// segments up to the scan ([`read_segment`]), checks the scan header against them
/// ([`scan_header`]) and decodes the scan.
fn decode_with(data: &[u8], colour: bool, whole: bool, avx2: bool) -> Result<Decoded, Skip> {
    if data.len() < 4 || data[0] != 0xFF || data[1] != 0xD8 {
        return Err(Skip::Corrupt("no start-of-image marker"));
    }
    let mut headers = Headers {
        tables: Tables {
            quant: [None; 4],
            dc: [None, None, None, None],
            ac: [None, None, None, None],
        },
        frame: None,
        restart: 0,
    };
    let mut pos = 2usize;
    loop {
        if pos + 4 > data.len() {
            return Err(Skip::Corrupt("no scan"));
        }
        if data[pos] != 0xFF {
            return Err(Skip::Corrupt("expected a marker"));
        }
        let marker = data[pos + 1];
        if marker == 0xFF {
            pos += 1;
            continue;
        }
        // A marker without a segment (or a stuffed zero) has no place among the headers: the
        // general decoder reads a length after it, or skips the zero as a fill byte.
        if matches!(marker, 0x00 | 0x01 | 0xD0..=0xD8) {
            return Err(Skip::Corrupt("a marker out of place in the headers"));
        }
        let len = be16(&data[pos + 2..]);
        let seg = data
            .get(pos + 4..pos + 2 + len.max(2))
            .ok_or(Skip::Corrupt("segment past the end"))?;
        if marker == 0xDA {
            let scan = scan_header(seg, &mut headers, colour, whole)?;
            return decode_scan(&scan, &data[pos + 2 + len..], avx2);
        }
        read_segment(&mut headers, marker, seg, len)?;
        pos += 2 + len;
    }
}

/// The tables a file defines before its scan, by destination (0..=3).
struct Tables {
    /// In the table's own (zigzag) order.
    quant: [Option<Quant>; 4],
    dc: [Option<Huffman>; 4],
    ac: [Option<Huffman>; 4],
}

/// What the header segments before the scan set.
struct Headers {
    tables: Tables,
    /// The frame header: (width, height, components).
    frame: Option<(usize, usize, Vec<Component>)>,
    /// MCUs per restart interval (0: none).
    restart: usize,
}

/// One header segment before the scan (marker `marker`, length field `len`, contents
/// `seg`) into `headers`; what this decoder does not handle is refused here, others
/// (application data, comments) skipped.
fn read_segment(headers: &mut Headers, marker: u8, seg: &[u8], len: usize) -> Result<(), Skip> {
    match marker {
        0xDB => read_quant_tables(seg, &mut headers.tables.quant)?,
        0xC4 => read_huffman_tables(seg, &mut headers.tables)?,
        0xC0 | 0xC1 => {
            if headers.frame.is_some() {
                return Err(Skip::Corrupt("two frame headers"));
            }
            headers.frame = Some(read_frame_header(seg)?);
        }
        0xC2 | 0xC3 | 0xC5..=0xC7 | 0xC9..=0xCB | 0xCD..=0xCF => {
            return Err(Skip::Unsupported("not sequential Huffman"));
        }
        0xDD => {
            if len != 4 {
                return Err(Skip::Corrupt("restart interval"));
            }
            headers.restart = be16(seg);
        }
        0xCC | 0xDC => return Err(Skip::Unsupported("DAC or DNL segment")),
        0xD9 => return Err(Skip::Corrupt("end of image before a scan")),
        _ => {}
    }
    Ok(())
}

/// A DQT segment: one or more quantisation tables, 8- or 16-bit.
fn read_quant_tables(seg: &[u8], quant: &mut [Option<Quant>; 4]) -> Result<(), Skip> {
    let mut s = seg;
    while !s.is_empty() {
        let (p, t) = ((s[0] >> 4) as usize, (s[0] & 15) as usize);
        let n = if p == 0 { 64 } else { 128 };
        if t > 3 || p > 1 || s.len() < 1 + n {
            return Err(Skip::Corrupt("quantisation table"));
        }
        // In the table's own (zigzag) order.
        let mut q = [0i32; PAST];
        for (k, v) in q[..64].iter_mut().enumerate() {
            *v = if p == 0 {
                s[1 + k] as i32
            } else {
                be16(&s[1 + 2 * k..]) as i32
            };
        }
        quant[t] = Some(q);
        s = &s[1 + n..];
    }
    Ok(())
}

/// A DHT segment: one or more DC or AC Huffman tables.
fn read_huffman_tables(seg: &[u8], tables: &mut Tables) -> Result<(), Skip> {
    let mut s = seg;
    while !s.is_empty() {
        if s.len() < 17 {
            return Err(Skip::Corrupt("Huffman table"));
        }
        let (class, t) = (s[0] >> 4, (s[0] & 15) as usize);
        let counts: [u8; 16] = s[1..17].try_into().unwrap();
        let n: usize = counts.iter().map(|&c| c as usize).sum();
        if t > 3 || class > 1 || s.len() < 17 + n {
            return Err(Skip::Corrupt("Huffman table"));
        }
        // A DC difference has at most 15 bits (the general decoder's rule).
        if class == 0 && s[17..17 + n].iter().any(|&v| v > 15) {
            return Err(Skip::Corrupt("DC Huffman table symbols"));
        }
        let table = Huffman::new(&counts, &s[17..17 + n], class == 1)?;
        if class == 0 {
            tables.dc[t] = Some(table);
        } else {
            tables.ac[t] = Some(table);
        }
        s = &s[17 + n..];
    }
    Ok(())
}

/// A baseline or extended sequential frame header (SOF0, SOF1): 8-bit, grey or three
/// components, sampling factors 1 or 2, the height in the header. Returns (width, height,
/// components).
fn read_frame_header(seg: &[u8]) -> Result<(usize, usize, Vec<Component>), Skip> {
    if seg.len() < 6 || seg[0] != 8 {
        return Err(Skip::Unsupported("not 8-bit"));
    }
    let (height, width, n) = (be16(&seg[1..]), be16(&seg[3..]), seg[5] as usize);
    if !(n == 1 || n == 3) || seg.len() < 6 + 3 * n {
        return Err(Skip::Unsupported("not grey or three components"));
    }
    if width == 0 || height == 0 {
        return Err(Skip::Unsupported("height in a DNL marker"));
    }
    if width * height > crate::decode::MAX_PIXELS {
        return Err(Skip::Unsupported("more pixels than a frame may have"));
    }
    let comps: Vec<Component> = seg[6..6 + 3 * n]
        .chunks_exact(3)
        .map(|c| Component {
            id: c[0],
            h: (c[1] >> 4) as usize,
            v: (c[1] & 15) as usize,
            tq: c[2] as usize,
        })
        .collect();
    if comps
        .iter()
        .any(|c| !(1..=2).contains(&c.h) || !(1..=2).contains(&c.v) || c.tq > 3)
    {
        return Err(Skip::Unsupported("sampling factors"));
    }
    Ok((width, height, comps))
}

/// The scan header (SOS segment `seg`) checked against the frame and the tables: one
/// interleaved scan of every component, the luma not subsampled, a chroma sampling this
/// decoder upsamples (when `colour`), every table present. Gives what the scan decode needs.
fn scan_header<'h>(
    seg: &[u8],
    headers: &'h mut Headers,
    colour: bool,
    whole: bool,
) -> Result<Scan<'h>, Skip> {
    let Headers {
        tables,
        frame,
        restart,
    } = headers;
    let (width, height, comps) = frame.take().ok_or(Skip::Corrupt("scan before the frame"))?;
    let Tables { quant, dc, ac } = &*tables;
    let ns = *seg.first().ok_or(Skip::Corrupt("scan header"))? as usize;
    if seg.len() != 1 + 2 * ns + 3 {
        return Err(Skip::Corrupt("scan header length"));
    }
    if ns != comps.len() {
        return Err(Skip::Unsupported("a scan per component"));
    }
    let tail = &seg[1 + 2 * ns..];
    if tail[0] != 0 || tail[1] != 63 || tail[2] != 0 {
        return Err(Skip::Unsupported("spectral selection"));
    }
    let mut scan_comps = Vec::with_capacity(ns);
    for c in seg[1..1 + 2 * ns].chunks_exact(2) {
        let i = comps
            .iter()
            .position(|f| f.id == c[0])
            .ok_or(Skip::Corrupt("scan component"))?;
        if scan_comps.iter().any(|&(j, _, _)| j == i) {
            return Err(Skip::Corrupt("scan component twice"));
        }
        let (td, ta) = ((c[1] >> 4) as usize, (c[1] & 15) as usize);
        let d = dc.get(td).and_then(Option::as_ref);
        let a = ac.get(ta).and_then(Option::as_ref);
        let (Some(d), Some(a)) = (d, a) else {
            return Err(Skip::Corrupt("missing Huffman table"));
        };
        scan_comps.push((i, d, a));
    }
    let luma = comps[0];
    let (hmax, vmax) = (
        comps.iter().map(|c| c.h).max().unwrap(),
        comps.iter().map(|c| c.v).max().unwrap(),
    );
    if comps.len() > 1 && (luma.h != hmax || luma.v != vmax) {
        return Err(Skip::Unsupported("luma subsampled"));
    }
    let colour = colour && comps.len() == 3;
    // The chroma at the luma's sampling or at half of it across, down or both,
    // both chroma components alike.
    let (c1, c2) = (comps.get(1), comps.get(2));
    if colour
        && !(c1.map(|c| (c.h, c.v)) == c2.map(|c| (c.h, c.v))
            && c1.is_some_and(|c| {
                (luma.h == c.h || luma.h == 2 * c.h) && (luma.v == c.v || luma.v == 2 * c.v)
            }))
    {
        return Err(Skip::Unsupported("chroma sampling"));
    }
    // Every component's table, used or not (as the general decoder asks).
    if comps.iter().any(|c| quant[c.tq].is_none()) {
        return Err(Skip::Corrupt("missing quantisation table"));
    }
    let used = if colour { comps.len() } else { 1 };
    let q = comps[..used]
        .iter()
        .map(|c| quant[c.tq].ok_or(Skip::Corrupt("missing quantisation table")))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Scan {
        width,
        height,
        comps: scan_comps,
        frame: comps,
        quant: q,
        colour,
        restart: *restart,
        whole,
    })
}

/// Extra zero bytes after the unstuffed data: a refill reads 8 bytes from up to 8 bytes
/// past the last one consumed.
const PADDING: usize = 32;

/// Restart intervals in the unstuffed data: (start, length), bytes.
type Intervals = Vec<(usize, usize)>;

/// The entropy-coded data from `data` on, unstuffed, its restart intervals, and whether it
/// ended at the end of image (else at another marker, which the caller judges). Ends at the
/// first marker other than a restart; the restart markers must count up (modulo 8).
fn unstuff(data: &[u8]) -> Result<(Vec<u8>, Intervals, bool), Skip> {
    let mut out = Vec::with_capacity(data.len() + PADDING);
    let mut intervals = Vec::new();
    let mut start = 0usize;
    let mut pos = 0usize;
    loop {
        let Some(i) = memchr::memchr(0xFF, &data[pos..]) else {
            return Err(Skip::Corrupt("truncated scan"));
        };
        out.extend_from_slice(&data[pos..pos + i]);
        pos += i;
        match data.get(pos + 1) {
            Some(0x00) => {
                out.push(0xFF);
                pos += 2;
            }
            // Fill bytes before a marker.
            Some(0xFF) => pos += 1,
            Some(&m @ 0xD0..=0xD7) => {
                if (m - 0xD0) as usize != intervals.len() % 8 {
                    return Err(Skip::Corrupt("restart marker out of order"));
                }
                intervals.push((start, out.len() - start));
                start = out.len();
                pos += 2;
            }
            Some(&m) => {
                intervals.push((start, out.len() - start));
                out.resize(out.len() + PADDING, 0);
                return Ok((out, intervals, m == 0xD9));
            }
            None => return Err(Skip::Corrupt("truncated scan")),
        }
    }
}

/// Whether a restart interval (`restart`) or the scan's last stretch of `len` bytes held
/// exactly the `bits` read of it: not fewer (the data ran out: a truncated or damaged scan),
/// and not a whole byte more (data left over: damaged).
fn interval_ends(bits: usize, len: usize, restart: bool) -> Result<(), Skip> {
    if bits > 8 * len {
        Err(Skip::Corrupt("truncated scan"))
    } else if 8 * len - bits < 8 {
        Ok(())
    } else if restart {
        Err(Skip::Corrupt(
            "scan data left over past the last MCU of a restart interval",
        ))
    } else {
        Err(Skip::Corrupt("scan data left over past the last MCU"))
    }
}

fn decode_scan(scan: &Scan, entropy: &[u8], avx2: bool) -> Result<Decoded, Skip> {
    #[cfg(target_arch = "x86_64")]
    if avx2 && is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just above).
        return unsafe { decode_scan_avx2(scan, entropy) };
    }
    decode_scan_body::<false>(scan, entropy)
}

/// [`decode_scan_body`] compiled for AVX2 (the IDCT's lanes are eight wide).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn decode_scan_avx2(scan: &Scan, entropy: &[u8]) -> Result<Decoded, Skip> {
    decode_scan_body::<true>(scan, entropy)
}

#[inline(always)]
fn decode_scan_body<const AVX2: bool>(scan: &Scan, entropy: &[u8]) -> Result<Decoded, Skip> {
    let (clean, intervals, at_end) = unstuff(entropy)?;
    match (at_end, decode_intervals::<AVX2>(scan, &clean, &intervals)) {
        (true, r) => r,
        // Scan data that decodes up to a marker other than the end of image: another scan (or
        // a DNL), the general decoder's; data it does not hold whole, corrupt.
        (false, Ok(d)) => {
            dualbracket_core::buffers::give_u8(d.pixels);
            if let Some(y) = d.luma {
                dualbracket_core::buffers::give_u8(y);
            }
            Err(Skip::Unsupported("more than one scan"))
        }
        (false, Err(Skip::Corrupt(_))) => Err(Skip::Corrupt("a marker inside the scan data")),
        (false, Err(e)) => Err(e),
    }
}

/// The MCUs of the scan from its unstuffed data `clean` and restart intervals: the MCU grid
/// ([`mcu_grid`]), then MCU by MCU ([`decode_mcu`]) into a band per component, each MCU
/// row written out once complete ([`BandWriter`]), and last the checks that the data ended
/// where the last MCU did ([`scan_ends`]).
#[inline(always)]
fn decode_intervals<const AVX2: bool>(
    scan: &Scan,
    clean: &[u8],
    intervals: &[(usize, usize)],
) -> Result<Decoded, Skip> {
    let g = mcu_grid(scan, intervals)?;
    let (total, per, mcux) = (g.total, g.per, g.mcux);
    let mut out = BandWriter::new(scan, &g);
    // Coefficients in natural order, and the scratch slot (always reset).
    let mut block = [0i32; 65];
    let mut preds = vec![0i32; scan.comps.len()];
    let mut r = Bits::new(&clean[intervals[0].0..]);
    for mcu in 0..total {
        if mcu % per == 0 && mcu > 0 {
            // The next restart interval: the last one must have held what was read of it.
            let n = mcu / per;
            interval_ends(r.consumed_bits(), intervals[n - 1].1, true)?;
            r = Bits::new(&clean[intervals[n].0..]);
            preds.fill(0);
        }
        let (mx, my) = (mcu % mcux, mcu / mcux);
        decode_mcu::<AVX2>(scan, &g, mx, &mut r, &mut preds, &mut block, &mut out.bands)?;
        if r.overrun {
            return Err(Skip::Corrupt("truncated scan"));
        }
        if mx + 1 != mcux {
            continue;
        }
        out.row_complete(scan, &g, my);
    }
    let (pixels, luma) = out.finish(scan, &g);
    scan_ends(scan, &r, intervals, (total - 1) / per)?;
    Ok(Decoded {
        width: scan.width,
        height: scan.height,
        channels: if scan.colour { 3 } else { 1 },
        pixels,
        luma: scan.colour.then_some(luma),
    })
}

/// A scan's MCU grid and the layout of its bands (one MCU row of a component).
struct McuGrid {
    /// The luma's sampling factors, the largest.
    hmax: usize,
    /// MCU height, pixels.
    mh: usize,
    /// MCUs across, down and in all.
    mcux: usize,
    mcuy: usize,
    total: usize,
    /// MCUs per restart interval.
    per: usize,
    /// The stored components: the three, or the luma alone.
    stored: usize,
    /// Per stored component, its band's (row stride, rows).
    geometry: Vec<(usize, usize)>,
    /// Per scan component, its blocks in an MCU (across, down).
    layout: Vec<(usize, usize)>,
    /// Whether the chroma is halved down (then a band's rows are written once the next band
    /// is decoded: its last rows blend the next band's first chroma row).
    halved_down: bool,
}

/// The scan's MCU grid, once the data is known to hold it: enough restart intervals, and
/// at least 2 bits a block (a DC code and an end of block), so that a file whose data
/// cannot hold its frame is refused before its pixels are allocated.
fn mcu_grid(scan: &Scan, intervals: &[(usize, usize)]) -> Result<McuGrid, Skip> {
    // A frame component's sampling factors (a grey image's one component: one block an MCU,
    // whatever its header says); the luma's are the largest.
    let grey = scan.frame.len() == 1;
    let factors = |i: usize| {
        if grey {
            (1, 1)
        } else {
            (scan.frame[i].h, scan.frame[i].v)
        }
    };
    let (hmax, vmax) = factors(0);
    let (mw, mh) = (8 * hmax, 8 * vmax);
    let (mcux, mcuy) = (scan.width.div_ceil(mw), scan.height.div_ceil(mh));
    let total = mcux * mcuy;
    let per = if scan.restart == 0 {
        total
    } else {
        scan.restart
    };
    if intervals.len() < total.div_ceil(per) {
        return Err(Skip::Corrupt("restart markers missing"));
    }
    let blocks: usize = scan
        .comps
        .iter()
        .map(|&(i, _, _)| factors(i).0 * factors(i).1)
        .sum();
    let data_bits: usize = 8 * intervals.iter().map(|&(_, len)| len).sum::<usize>();
    if data_bits < 2 * blocks * total {
        return Err(Skip::Corrupt("scan data too short for the frame"));
    }
    let stored = scan.quant.len();
    let geometry: Vec<(usize, usize)> = (0..stored)
        .map(|i| {
            let (ch, cv) = factors(i);
            (8 * ch * mcux, 8 * cv)
        })
        .collect();
    let layout: Vec<(usize, usize)> = scan.comps.iter().map(|&(i, _, _)| factors(i)).collect();
    let halved_down = scan.colour && geometry[1].1 < mh;
    Ok(McuGrid {
        hmax,
        mh,
        mcux,
        mcuy,
        total,
        per,
        stored,
        geometry,
        layout,
        halved_down,
    })
}

/// One MCU (column `mx` of its row): each scan component's blocks, decoded, dequantised and
/// transformed into its band when the component is stored, else only read past.
#[inline(always)]
fn decode_mcu<const AVX2: bool>(
    scan: &Scan,
    g: &McuGrid,
    mx: usize,
    r: &mut Bits,
    preds: &mut [i32],
    block: &mut [i32; 65],
    bands: &mut [Vec<u8>],
) -> Result<(), Skip> {
    for (j, &(i, d, a)) in scan.comps.iter().enumerate() {
        let (bh, bv) = g.layout[j];
        for by in 0..bv {
            for bx in 0..bh {
                if i < g.stored {
                    let any = decode_block::<true>(r, d, a, &scan.quant[i], &mut preds[j], block)?;
                    let stride = g.geometry[i].0;
                    let out = &mut bands[i][8 * by * stride + 8 * (mx * bh + bx)..];
                    #[cfg(target_arch = "x86_64")]
                    if AVX2 && any {
                        // SAFETY: AVX2 is only asked for where the CPU has it
                        // (decode_scan); the block's 8 rows lie within `out`.
                        unsafe { idct_block_avx2(block, out, stride) };
                    } else {
                        idct_block(block, any, out, stride);
                    }
                    #[cfg(not(target_arch = "x86_64"))]
                    idct_block(block, any, out, stride);
                    *block = [0; 65];
                } else {
                    decode_block::<false>(r, d, a, &scan.quant[0], &mut preds[j], block)?;
                }
            }
        }
    }
    Ok(())
}

/// The decoded bands on their way into the image: the stored components, one MCU row at a
/// time into a band per component, then written out (cropped, upsampled, converted to RGB)
/// row by row.
struct BandWriter {
    /// The band being decoded, per stored component.
    bands: Vec<Vec<u8>>,
    /// Where the chroma is halved down: the band before the current one (written when the
    /// current one is complete), and the last chroma rows of the band before that (index 0,
    /// the luma, unused).
    previous: Vec<Vec<u8>>,
    above: Vec<Vec<u8>>,
    scratch: Upsampled,
    /// The image, `channels × width × height` bytes.
    pixels: Vec<u8>,
    /// With colour, the luma beside it (for the frame's luminance).
    luma: Vec<u8>,
}

impl BandWriter {
    fn new(scan: &Scan, g: &McuGrid) -> Self {
        let (w, h) = (scan.width, scan.height);
        let band = |i: usize| vec![0u8; g.geometry[i].0 * g.geometry[i].1];
        let channels = if scan.colour { 3 } else { 1 };
        BandWriter {
            bands: (0..g.stored).map(band).collect(),
            previous: if g.halved_down {
                (0..g.stored).map(band).collect()
            } else {
                Vec::new()
            },
            above: if g.halved_down {
                (0..g.stored)
                    .map(|i| vec![0u8; if i == 0 { 0 } else { g.geometry[i].0 }])
                    .collect()
            } else {
                Vec::new()
            },
            scratch: Upsampled::new(8 * g.mcux * g.hmax),
            // Written in full, so a recycled buffer will do.
            pixels: dualbracket_core::buffers::take_u8(channels * w * h),
            // Also written in full.
            luma: if scan.colour {
                dualbracket_core::buffers::take_u8(w * h)
            } else {
                Vec::new()
            },
        }
    }

    /// MCU row `my` is decoded into `bands`: writes its image rows (the luma alone: copied;
    /// colour: converted), or, where the chroma is halved down, the previous band's rows
    /// now that the next one's first chroma row is known. Inlined, so that the AVX2 build's
    /// copy converts with AVX2 too.
    #[inline(always)]
    fn row_complete(&mut self, scan: &Scan, g: &McuGrid, my: usize) {
        let (w, h, mh) = (scan.width, scan.height, g.mh);
        if !scan.colour {
            let stride = g.geometry[0].0;
            for dy in 0..mh.min(h - my * mh) {
                let y = my * mh + dy;
                self.pixels[w * y..w * (y + 1)].copy_from_slice(&self.bands[0][dy * stride..][..w]);
            }
        } else if !g.halved_down {
            write_colour_band(
                &self.bands,
                None,
                None,
                &g.geometry,
                mh,
                my,
                (w, h),
                &mut self.scratch,
                &mut self.pixels,
                &mut self.luma,
            );
        } else {
            if my > 0 {
                let (up, down) = ((my > 1).then_some(&self.above), Some(&self.bands));
                write_colour_band(
                    &self.previous,
                    up,
                    down,
                    &g.geometry,
                    mh,
                    my - 1,
                    (w, h),
                    &mut self.scratch,
                    &mut self.pixels,
                    &mut self.luma,
                );
                for i in 1..g.stored {
                    let (stride, rows) = g.geometry[i];
                    self.above[i].copy_from_slice(&self.previous[i][(rows - 1) * stride..]);
                }
            }
            std::mem::swap(&mut self.previous, &mut self.bands);
        }
    }

    /// Writes the last band where it waited for a next one (chroma halved down); returns
    /// the image and, with colour, its luma.
    #[inline(always)]
    fn finish(mut self, scan: &Scan, g: &McuGrid) -> (Vec<u8>, Vec<u8>) {
        if g.halved_down {
            let up = (g.mcuy > 1).then_some(&self.above);
            write_colour_band(
                &self.previous,
                up,
                None,
                &g.geometry,
                g.mh,
                g.mcuy - 1,
                (scan.width, scan.height),
                &mut self.scratch,
                &mut self.pixels,
                &mut self.luma,
            );
        }
        (self.pixels, self.luma)
    }
}

/// Whether the scan's data ended where its last MCU did (in restart interval `last`). For
/// a `whole` scan, exactly there (and past it at most an empty interval); for the first
/// rows only, not before.
fn scan_ends(scan: &Scan, r: &Bits, intervals: &[(usize, usize)], last: usize) -> Result<(), Skip> {
    if scan.whole {
        interval_ends(r.consumed_bits(), intervals[last].1, false)?;
        // Past the last interval, at most an empty one (a restart marker before the end).
        if intervals[last + 1..].iter().any(|&(_, len)| len > 0) {
            return Err(Skip::Corrupt("scan data past the last MCU"));
        }
    } else if r.consumed_bits() > 8 * intervals[last].1 {
        return Err(Skip::Corrupt("truncated scan"));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use jpeg_encoder::SamplingFactor as S;
    use zune_jpeg::zune_core::colorspace::ColorSpace;
    use zune_jpeg::zune_core::options::DecoderOptions;

    /// zune-jpeg's luma of `data`.
    fn zune_luma(data: &[u8]) -> Vec<u8> {
        let opts = DecoderOptions::default().jpeg_set_out_colorspace(ColorSpace::Luma);
        zune_jpeg::JpegDecoder::new_with_options(data, opts)
            .decode()
            .unwrap()
    }

    /// zune-jpeg's RGB of `data`.
    fn zune_rgb(data: &[u8]) -> Vec<u8> {
        let opts = DecoderOptions::default().jpeg_set_out_colorspace(ColorSpace::RGB);
        zune_jpeg::JpegDecoder::new_with_options(data, opts)
            .decode()
            .unwrap()
    }

    /// Texture, sharp edges and flat patches (whose blocks carry a DC only).
    fn image(w: usize, h: usize, seed: u32) -> Vec<u8> {
        let mut x = seed;
        (0..3 * w * h)
            .map(|i| {
                x = x.wrapping_mul(1664525).wrapping_add(1013904223);
                let (px, py) = (i / 3 % w, i / 3 / w);
                if (px / 16 + py / 16) % 3 == 0 {
                    (60 + 40 * (i % 3)) as u8
                } else if (px / 5) % 2 == 0 {
                    ((px * 7 + py * 3 + i % 3 * 50) as u32 + (x >> 26)) as u8
                } else {
                    (x >> 24) as u8
                }
            })
            .collect()
    }

    fn encode(w: usize, h: usize, sampling: Option<S>, restart: u16, quality: u8) -> Vec<u8> {
        let rgb = image(w, h, (w * 31 + h) as u32);
        let mut out = Vec::new();
        let mut enc = jpeg_encoder::Encoder::new(&mut out, quality);
        enc.set_restart_interval(restart);
        match sampling {
            Some(s) => {
                enc.set_sampling_factor(s);
                enc.encode(&rgb, w as u16, h as u16, jpeg_encoder::ColorType::Rgb)
                    .unwrap();
            }
            None => {
                let grey: Vec<u8> = rgb.iter().step_by(3).copied().collect();
                enc.encode(&grey, w as u16, h as u16, jpeg_encoder::ColorType::Luma)
                    .unwrap();
            }
        }
        out
    }

    /// Each AC table's entries against decoding the same bits one code at a time: the
    /// first coefficient always, the second wherever it fits whole in what is left (and
    /// never after an end of block).
    #[test]
    fn whole_coefficient_entries_decode_as_the_codes_one_at_a_time() {
        let data = encode(64, 64, Some(S::R_4_4_4), 0, 90);
        let mut tables = 0;
        let mut pos = 2;
        while data[pos + 1] != 0xDA {
            let len = be16(&data[pos + 2..]);
            let mut s = &data[pos + 4..pos + 2 + len];
            while data[pos + 1] == 0xC4 && !s.is_empty() {
                let counts: [u8; 16] = s[1..17].try_into().unwrap();
                let n: usize = counts.iter().map(|&c| c as usize).sum();
                if s[0] >> 4 == 1 {
                    let t = Huffman::new(&counts, &s[17..17 + n], true).unwrap();
                    check_entries(&t);
                    tables += 1;
                }
                s = &s[17 + n..];
            }
            pos += 2 + len;
        }
        assert_eq!(tables, 2, "the luma's and the chroma's AC tables");
    }

    /// One code and its value bits at the top of `bits` (FAST_BITS wide): (skip, value,
    /// bits taken), if they fit.
    fn one_code(t: &Huffman, bits: u32, avail: u32) -> Option<(u32, i32, u32)> {
        let f = t.fast[((bits << (FAST_BITS - avail)) & (FAST_SIZE as u32 - 1)) as usize];
        let (len, sym) = ((f >> 8) as u32, (f & 0xFF) as u32);
        if f == 0 || len > avail {
            return None;
        }
        let (run, size) = (sym >> 4, sym & 15);
        if size == 0 {
            return Some((if run == 15 { 15 } else { END_OF_BLOCK }, 0, len));
        }
        if len + size > avail {
            return None;
        }
        let v = (bits >> (avail - len - size)) & ((1 << size) - 1);
        Some((run, extend(v as i32, size), len + size))
    }

    fn check_entries(t: &Huffman) {
        let (mut singles, mut pairs) = (0, 0);
        for i in 0..FAST_SIZE as u32 {
            let e = t.whole[i as usize];
            let first = one_code(t, i, FAST_BITS);
            let Some(first) = first else {
                assert_eq!(e, 0, "entry {i:#b}: no whole first coefficient");
                continue;
            };
            let left = FAST_BITS - first.2;
            let second = (first.0 != END_OF_BLOCK && left > 0)
                .then(|| one_code(t, i & ((1 << left) - 1), left))
                .flatten();
            let field = |shift: u32| (e >> shift) & 0xFF;
            assert_eq!(field(8) as u32, first.2, "entry {i:#b}");
            assert_eq!(field(16) as u32, first.0, "entry {i:#b}");
            assert_eq!((e >> 32) as i16 as i32, first.1, "entry {i:#b}");
            let (s2, v2, l2) = second.unwrap_or((0, 0, 0));
            assert_eq!(field(0) as u32, first.2 + l2, "entry {i:#b}");
            assert_eq!(field(24) as u32, s2, "entry {i:#b}");
            assert_eq!((e >> 48) as i16 as i32, v2, "entry {i:#b}");
            singles += 1;
            pairs += second.is_some() as usize;
        }
        assert!(singles > 0 && pairs > 0, "{singles} entries, {pairs} pairs");
    }

    #[test]
    fn unzigzag_walks_the_antidiagonals() {
        // Anti-diagonal d = x + y, walked upwards (x rising) when d is even... as JPEG's
        // zigzag: down-left on odd diagonals, up-right on even ones.
        let mut order: Vec<usize> = Vec::new();
        for d in 0..15usize {
            let cells: Vec<usize> = (0..8)
                .filter_map(|y: usize| d.checked_sub(y).filter(|&x| x < 8).map(|x| y * 8 + x))
                .collect();
            if d % 2 == 0 {
                order.extend(cells.iter().rev());
            } else {
                order.extend(cells.iter());
            }
        }
        let table: Vec<usize> = UNZIGZAG.iter().map(|&z| z as usize).collect();
        assert_eq!(table, order);
        assert!(UNZIGZAG_PAST[64..].iter().all(|&z| z == 64));
    }

    #[test]
    fn equals_zune_jpeg_on_every_sampling_restart_interval_size_and_quality() {
        let mut cases = 0;
        for (w, h) in [(1, 1), (7, 5), (16, 16), (37, 23), (53, 97), (130, 67)] {
            for sampling in [
                None,
                Some(S::R_4_4_4),
                Some(S::R_4_2_2),
                Some(S::R_4_2_0),
                Some(S::R_4_4_0),
            ] {
                for restart in [0u16, 1, 3] {
                    for quality in [30u8, 90, 100] {
                        let data = encode(w, h, sampling, restart, quality);
                        let got = decode_luma(&data).unwrap_or_else(|e| {
                            panic!("{w}x{h} {sampling:?} ri {restart} q {quality}: {e:?}")
                        });
                        assert_eq!((got.width, got.height), (w, h));
                        assert!(
                            got.pixels == zune_luma(&data),
                            "{w}x{h} {sampling:?} ri {restart} q {quality}"
                        );
                        // The colour (a grey image: its grey).
                        match (sampling, decode_rgb(&data)) {
                            (None, Ok(grey)) => assert_eq!(grey.pixels, got.pixels),
                            (Some(s), Ok(rgb)) => {
                                assert_eq!(rgb.channels, 3);
                                let want = zune_rgb(&data);
                                if rgb.pixels != want {
                                    let bad = rgb
                                        .pixels
                                        .iter()
                                        .zip(&want)
                                        .position(|(a, b)| a != b)
                                        .unwrap();
                                    panic!("{w}x{h} {s:?} RGB ri {restart} q {quality}: first difference at pixel {} ({}, {}) channel {}: {} vs {}",
                                        bad / 3, bad / 3 % w, bad / 3 / w, bad % 3, rgb.pixels[bad], want[bad]);
                                }
                            }
                            (s, r) => panic!("{s:?}: {:?}", r.map(|d| d.channels)),
                        }
                        cases += 1;
                    }
                }
            }
        }
        assert_eq!(cases, 6 * 5 * 3 * 3);
    }

    #[test]
    fn the_plain_build_gives_the_avx2_build_s_bytes() {
        for (sampling, quality) in [
            (Some(S::R_4_2_0), 95u8),
            (Some(S::R_4_4_4), 100),
            (None, 50),
        ] {
            let data = encode(203, 77, sampling, 2, quality);
            let plain = decode_with(&data, false, true, false).unwrap();
            let fast = decode_with(&data, false, true, true).unwrap();
            assert_eq!(plain.pixels, fast.pixels);
            assert_eq!(plain.pixels, zune_luma(&data));
            if sampling.is_some() {
                let plain = decode_with(&data, true, true, false).unwrap();
                let fast = decode_with(&data, true, true, true).unwrap();
                assert_eq!(plain.pixels, fast.pixels);
                assert_eq!(plain.pixels, zune_rgb(&data));
            }
        }
    }

    /// The AVX2 block transform against the plain one, bit for bit: whole blocks, blocks
    /// within their top-left 4 × 4 (a defocused frame's), and such blocks with one
    /// coefficient outside it; values up to the extremes of 12-bit coefficients times 8-bit
    /// steps (where the sums wrap, in both alike).
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn avx2_block_transform_equals_the_plain_one() {
        if !is_x86_feature_detected!("avx2") {
            return;
        }
        let mut seed = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = |m: i32| {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed % (2 * m as u64 + 1)) as i32 - m
        };
        for case in 0..3000 {
            let mut block = [0i32; 65];
            let reach = [8, 4, 4][case % 3];
            let m = [50, 1000, 2047 * 255][case / 3 % 3];
            for r in 0..reach {
                for c in 0..reach {
                    block[8 * r + c] = next(m);
                }
            }
            if case % 3 == 2 {
                let (r, c) = if case % 2 == 0 {
                    (4 + case % 4, case % 8)
                } else {
                    (case % 4, 4 + case % 4)
                };
                block[8 * r + c] = next(m).max(1);
            }
            let (mut plain, mut fast) = ([0u8; 64], [0u8; 64]);
            idct_block(&block, true, &mut plain, 8);
            // SAFETY: AVX2 was checked above; the output is 8 rows of 8.
            unsafe { idct_block_avx2(&block, &mut fast, 8) };
            assert_eq!(plain, fast, "case {case}: {:?}", &block[..64]);
        }
    }

    #[test]
    fn the_real_stacks_decode_as_zune_jpeg_decodes_them() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data");
        let mut checked = 0;
        for dir in ["focus-stack-pcb", "phone-balls-unaligned", "pixel5-metric"] {
            let Ok(entries) = std::fs::read_dir(root.join(dir)) else {
                continue;
            };
            let mut files: Vec<_> = entries
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.extension().is_some_and(|x| x.eq_ignore_ascii_case("jpg")))
                .collect();
            files.sort();
            for f in files.iter().take(2) {
                let data = std::fs::read(f).unwrap();
                match decode_rgb(&data) {
                    Ok(img) => assert!(img.pixels == zune_rgb(&data), "{}", f.display()),
                    Err(Skip::Unsupported(_)) => {}
                    Err(e) => panic!("{}: {e:?}", f.display()),
                }
                match decode_luma(&data) {
                    Ok(img) => {
                        assert!(img.pixels == zune_luma(&data), "{}", f.display());
                        checked += 1;
                    }
                    // A kind of file this decoder leaves to zune-jpeg is fine; a real
                    // camera file it calls corrupt is not.
                    Err(Skip::Unsupported(_)) => {}
                    Err(e) => panic!("{}: {e:?}", f.display()),
                }
            }
        }
        eprintln!("{checked} real frames equal zune-jpeg's");
    }

    /// Files written by libjpeg-turbo's `cjpeg` (optimised Huffman tables with long codes,
    /// restart intervals in rows and blocks, every sampling it writes, 16-bit quantisation
    /// tables at quality 10, grey): the same bytes as zune-jpeg's. Skipped (with a note)
    /// where `cjpeg` is not installed, unless `DUALBRACKET_REQUIRE_CJPEG` is set (CI).
    #[test]
    fn libjpeg_turbo_files_decode_as_zune_jpeg_decodes_them() {
        use std::process::Command;
        if Command::new("cjpeg").arg("-version").output().is_err() {
            assert!(
                std::env::var_os("DUALBRACKET_REQUIRE_CJPEG").is_none(),
                "cjpeg (libjpeg-turbo-progs) is required here"
            );
            eprintln!("note: cjpeg not installed; libjpeg-turbo's files not checked");
            return;
        }
        let dir = tempfile::tempdir().unwrap();
        let mut checked = 0;
        for (w, h) in [(97usize, 61usize), (256, 128)] {
            let rgb = image(w, h, 77);
            let ppm = dir.path().join(format!("in{w}.ppm"));
            let mut bytes = format!("P6\n{w} {h}\n255\n").into_bytes();
            bytes.extend_from_slice(&rgb);
            std::fs::write(&ppm, bytes).unwrap();
            let options: &[&[&str]] = &[
                &["-quality", "95"],
                &["-quality", "100", "-optimize"],
                &["-quality", "10", "-optimize"],
                &["-quality", "90", "-sample", "2x1", "-restart", "1"],
                &["-quality", "90", "-sample", "1x2", "-restart", "5B"],
                &[
                    "-quality",
                    "90",
                    "-sample",
                    "2x2",
                    "-optimize",
                    "-restart",
                    "2",
                ],
                &["-quality", "90", "-sample", "1x1", "-dct", "float"],
                &["-quality", "85", "-grayscale", "-optimize"],
                &["-quality", "97", "-baseline", "-smooth", "10"],
            ];
            for opts in options {
                let out = Command::new("cjpeg")
                    .args(*opts)
                    .arg(&ppm)
                    .output()
                    .unwrap();
                assert!(out.status.success(), "cjpeg {opts:?}");
                let data = out.stdout;
                let luma = decode_luma(&data).unwrap_or_else(|e| panic!("{opts:?}: {e:?}"));
                assert!(luma.pixels == zune_luma(&data), "{w}x{h} {opts:?}: luma");
                let rgb = decode_rgb(&data).unwrap_or_else(|e| panic!("{opts:?}: {e:?}"));
                if rgb.channels == 3 {
                    assert!(rgb.pixels == zune_rgb(&data), "{w}x{h} {opts:?}: RGB");
                }
                checked += 1;
            }
            // Progressive and arithmetic files go to zune-jpeg.
            for opts in [["-progressive"], ["-arithmetic"]] {
                let out = Command::new("cjpeg").args(opts).arg(&ppm).output().unwrap();
                assert!(matches!(
                    decode_luma(&out.stdout),
                    Err(Skip::Unsupported(_))
                ));
            }
        }
        assert_eq!(checked, 18);
    }

    #[test]
    fn other_kinds_are_left_to_the_general_decoder() {
        let rgb = image(40, 24, 5);
        let mut progressive = Vec::new();
        let mut enc = jpeg_encoder::Encoder::new(&mut progressive, 90);
        enc.set_progressive(true);
        enc.encode(&rgb, 40, 24, jpeg_encoder::ColorType::Rgb)
            .unwrap();
        assert!(matches!(
            decode_luma(&progressive),
            Err(Skip::Unsupported(_))
        ));
        // Horizontal chroma factor 4 (luma at 4 × 1): sampling factors above 2.
        let data = encode(40, 24, Some(S::R_4_1_1), 0, 90);
        assert!(matches!(decode_luma(&data), Err(Skip::Unsupported(_))));
        // Truncated: no end of image, or the scan cut short.
        let whole = encode(64, 48, Some(S::R_4_2_0), 0, 90);
        for cut in [whole.len() - 2, whole.len() / 2, whole.len() - 40] {
            assert!(
                matches!(decode_luma(&whole[..cut]), Err(Skip::Corrupt(_))),
                "{cut}"
            );
        }
        // Restart markers missing.
        let data = encode(64, 48, Some(S::R_4_2_0), 1, 90);
        let first = data
            .windows(2)
            .position(|w| w[0] == 0xFF && (0xD0..=0xD7).contains(&w[1]))
            .unwrap();
        let mut cut = data[..first].to_vec();
        cut.extend_from_slice(&[0xFF, 0xD9]);
        assert!(matches!(decode_luma(&cut), Err(Skip::Corrupt(_))));
    }

    #[test]
    fn damaged_scans_never_panic() {
        let whole = encode(96, 64, Some(S::R_4_2_0), 0, 90);
        let scan = whole.windows(2).rposition(|w| w == [0xFF, 0xDA]).unwrap() + 20;
        let mut x = 7u32;
        for _ in 0..300 {
            let mut data = whole.clone();
            for _ in 0..4 {
                x = x.wrapping_mul(1664525).wrapping_add(1013904223);
                let i = scan + (x as usize >> 8) % (data.len() - 2 - scan);
                data[i] = (x >> 3) as u8;
            }
            // Either a result of the right size or a reason; never a panic.
            if let Ok(img) = decode_luma(&data) {
                assert_eq!(img.pixels.len(), 96 * 64);
            }
        }
    }
}
