//! Reading and writing `.npy` arrays, alone or inside an `.npz` zip.
//!
//! Headers are parsed and written by `npyz`; the data bytes are moved in bulk
//! (64 KiB at a time), which is what makes large datasets quick to load and
//! save. `.npz` entries are written uncompressed ("stored", as `numpy.savez`
//! does, so the bytes can be read without inflating); stored and deflated
//! entries (`numpy.savez_compressed`) are read. Only C-ordered arrays of plain
//! dtypes are read.

use std::fs::File;
use std::io::{self, BufReader, BufWriter, Read, Seek, SeekFrom, Write};
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};

use npyz::{DType, Endianness, NpyHeader, Order, TypeChar, TypeStr, WriterBuilder};
use zip::write::SimpleFileOptions;
use zip::{CompressionMethod, ZipArchive, ZipWriter};

use crate::error::{fmt_dims, DataError};

const CHUNK: usize = 1 << 16;

/// The element type of an array, as far as macca reads it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Elem {
    F32,
    F64,
    U8,
    Bool,
    /// Signed integers of 8 and 4 bytes (action indices).
    I64,
    I32,
    /// Anything else (other integers, complex, strings, records, objects).
    Other,
}

/// What an array's `.npy` header says.
#[derive(Clone, Debug)]
pub struct ArrayInfo {
    /// The shape, as written.
    pub shape: Vec<u64>,
    /// numpy's dtype string, e.g. `'<f4'`.
    pub descr: String,
    pub elem: Elem,
    big_endian: bool,
    fortran: bool,
    header_len: u64,
}

impl ArrayInfo {
    /// Number of elements (`u64::MAX` for a shape whose product overflows, which
    /// no stored entry can match).
    pub(crate) fn len(&self) -> u64 {
        self.shape
            .iter()
            .try_fold(1u64, |acc, &d| acc.checked_mul(d))
            .unwrap_or(u64::MAX)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// numpy's name for the dtype (`float32`, `uint8`, ...) with its dtype string.
    pub(crate) fn dtype_name(&self) -> String {
        let name = match self.elem {
            Elem::F32 => "float32",
            Elem::F64 => "float64",
            Elem::U8 => "uint8",
            Elem::Bool => "bool",
            Elem::I64 => "int64",
            Elem::I32 => "int32",
            Elem::Other => return format!("'{}'", self.descr.trim_matches('\'')),
        };
        format!("{name} ('{}')", self.descr.trim_matches('\''))
    }

    fn item_size(&self) -> u64 {
        match self.elem {
            Elem::F32 => 4,
            Elem::F64 | Elem::I64 => 8,
            Elem::I32 => 4,
            Elem::U8 | Elem::Bool => 1,
            Elem::Other => 0,
        }
    }
}

/// The longest header read (numpy writes under 100 bytes for our arrays).
const MAX_HEADER: usize = 1 << 16;

/// Reads a `.npy` preamble and header text, and refuses a header that is
/// longer than [`MAX_HEADER`] or nests brackets beyond a dict holding one
/// shape tuple (a structured dtype, or damage: the header parser takes time
/// exponential in the nesting). Returns the bytes read.
fn read_header_bytes<R: Read>(r: &mut R) -> io::Result<Vec<u8>> {
    let bad = |m: String| io::Error::new(io::ErrorKind::InvalidData, m);
    let mut pre = [0u8; 8];
    r.read_exact(&mut pre)?;
    if &pre[..6] != b"\x93NUMPY" {
        return Err(bad("not a .npy file (no \\x93NUMPY magic)".into()));
    }
    let mut bytes = pre.to_vec();
    let len = match pre[6] {
        1 => {
            let mut b = [0u8; 2];
            r.read_exact(&mut b)?;
            bytes.extend_from_slice(&b);
            u16::from_le_bytes(b) as usize
        }
        2 | 3 => {
            let mut b = [0u8; 4];
            r.read_exact(&mut b)?;
            bytes.extend_from_slice(&b);
            u32::from_le_bytes(b) as usize
        }
        v => return Err(bad(format!("format version {v} (expected 1, 2 or 3)"))),
    };
    if len > MAX_HEADER {
        return Err(bad(format!("a header of {len} bytes (at most {MAX_HEADER})")));
    }
    let start = bytes.len();
    bytes.resize(start + len, 0);
    r.read_exact(&mut bytes[start..])?;
    let mut depth = 0usize;
    for &c in &bytes[start..] {
        match c {
            b'{' | b'(' | b'[' => {
                depth += 1;
                if depth > 2 || c == b'[' {
                    return Err(bad(
                        "header: expected a dict of descr, fortran_order and a shape tuple (a plain dtype)".into(),
                    ));
                }
            }
            b'}' | b')' | b']' => depth = depth.saturating_sub(1),
            _ => {}
        }
    }
    Ok(bytes)
}

/// Reads a `.npy` header; the reader is left at the first data byte.
pub(crate) fn read_info<R: Read>(r: &mut R) -> io::Result<ArrayInfo> {
    let bytes = read_header_bytes(r)?;
    let h = NpyHeader::from_reader(&mut bytes.as_slice())?;
    let header_len = bytes.len() as u64;
    let descr = h.dtype().descr();
    let (elem, big_endian) = match h.dtype() {
        DType::Plain(ts) => classify(&ts),
        _ => (Elem::Other, false),
    };
    Ok(ArrayInfo {
        shape: h.shape().to_vec(),
        descr,
        elem,
        big_endian,
        fortran: h.order() == Order::Fortran,
        header_len,
    })
}

fn classify(ts: &TypeStr) -> (Elem, bool) {
    let big = ts.endianness() == Endianness::Big;
    let elem = match (ts.type_char(), ts.size_field()) {
        (TypeChar::Float, 4) => Elem::F32,
        (TypeChar::Float, 8) => Elem::F64,
        (TypeChar::Uint, 1) => Elem::U8,
        (TypeChar::Bool, 1) => Elem::Bool,
        (TypeChar::Int, 8) => Elem::I64,
        (TypeChar::Int, 4) => Elem::I32,
        _ => Elem::Other,
    };
    (elem, big)
}

/// Why an array's bytes could not be read.
fn corrupt(label: &str, array: &str, msg: impl std::fmt::Display) -> DataError {
    DataError::CorruptArray {
        path: label.to_string(),
        array: array.to_string(),
        msg: msg.to_string(),
    }
}

/// Checks what can be checked before reading the data: a readable dtype, C
/// order, and (when known) that the stored size matches the header.
fn check_readable(info: &ArrayInfo, stored: Option<u64>, label: &str, array: &str) -> Result<(), DataError> {
    if info.elem == Elem::Other {
        return Err(DataError::Dtype {
            path: label.to_string(),
            array: array.to_string(),
            expected: "float32, float64, uint8, bool, int64 or int32".into(),
            got: info.dtype_name(),
        });
    }
    if info.fortran {
        return Err(corrupt(
            label,
            array,
            "stored in Fortran order, expected C order (numpy.ascontiguousarray)",
        ));
    }
    if let Some(size) = stored {
        let want = info
            .len()
            .checked_mul(info.item_size())
            .and_then(|b| b.checked_add(info.header_len));
        if want != Some(size) {
            let data = size.saturating_sub(info.header_len);
            return Err(corrupt(
                label,
                array,
                format!(
                    "holds {data} data bytes, expected {} for shape {} of {} (truncated or corrupt)",
                    info.len().saturating_mul(info.item_size()),
                    fmt_dims(&info.shape),
                    info.dtype_name()
                ),
            ));
        }
    }
    Ok(())
}

fn read_chunked<T>(r: &mut dyn Read, n: usize, item: usize, mut conv: impl FnMut(&[u8]) -> T) -> io::Result<Vec<T>> {
    let mut out = Vec::with_capacity(n);
    let mut buf = vec![0u8; CHUNK];
    let mut left = n * item;
    while left > 0 {
        let k = left.min(CHUNK);
        r.read_exact(&mut buf[..k])?;
        out.extend(buf[..k].chunks_exact(item).map(&mut conv));
        left -= k;
    }
    at_end(r)?;
    Ok(out)
}

/// Nothing follows the data the header promised. Reaching the end also makes
/// zip check the entry's CRC.
fn at_end(r: &mut dyn Read) -> io::Result<()> {
    let mut one = [0u8; 1];
    if r.read(&mut one)? != 0 {
        return Err(io::Error::new(
            io::ErrorKind::InvalidData,
            "more bytes than the header's shape",
        ));
    }
    Ok(())
}

/// The item size of `info`'s dtype and how one item becomes float32 (float64,
/// uint8, bool and the integer action indices converted).
fn f32_decoder(info: &ArrayInfo) -> io::Result<(usize, fn(&[u8], bool) -> f32)> {
    Ok(match info.elem {
        Elem::F32 => (4, |c, big| {
            let b = [c[0], c[1], c[2], c[3]];
            if big {
                f32::from_be_bytes(b)
            } else {
                f32::from_le_bytes(b)
            }
        }),
        Elem::F64 => (8, |c, big| {
            let b = [c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]];
            (if big {
                f64::from_be_bytes(b)
            } else {
                f64::from_le_bytes(b)
            }) as f32
        }),
        Elem::U8 | Elem::Bool => (1, |c, _| c[0] as f32),
        // Action indices: exact in float32 below 2^24 (the validation bounds them).
        Elem::I64 => (8, |c, big| {
            let b = [c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]];
            (if big {
                i64::from_be_bytes(b)
            } else {
                i64::from_le_bytes(b)
            }) as f32
        }),
        Elem::I32 => (4, |c, big| {
            let b = [c[0], c[1], c[2], c[3]];
            (if big {
                i32::from_be_bytes(b)
            } else {
                i32::from_le_bytes(b)
            }) as f32
        }),
        Elem::Other => return Err(io::Error::new(io::ErrorKind::InvalidData, "unsupported dtype")),
    })
}

fn body_f32(r: &mut dyn Read, info: &ArrayInfo) -> io::Result<Vec<f32>> {
    let (item, conv) = f32_decoder(info)?;
    let big = info.big_endian;
    read_chunked(r, info.len() as usize, item, |c| conv(c, big))
}

fn body_u8(r: &mut dyn Read, info: &ArrayInfo) -> io::Result<Vec<u8>> {
    match info.elem {
        Elem::U8 | Elem::Bool => read_chunked(r, info.len() as usize, 1, |c| c[0]),
        _ => Err(io::Error::new(io::ErrorKind::InvalidData, "expected a one-byte dtype")),
    }
}

fn write_header<W: Write>(w: &mut W, descr: &str, shape: &[u64]) -> io::Result<()> {
    let ts: TypeStr = descr
        .parse()
        .map_err(|e| io::Error::new(io::ErrorKind::InvalidInput, format!("{e}")))?;
    npyz::WriteOptions::new_header_only()
        .dtype(DType::Plain(ts))
        .shape(shape)
        .writer(w)
        .write_header_only()?;
    Ok(())
}

fn write_f32_body<W: Write>(w: &mut W, data: &[f32]) -> io::Result<()> {
    let mut buf = Vec::with_capacity(CHUNK);
    for chunk in data.chunks(CHUNK / 4) {
        buf.clear();
        for v in chunk {
            buf.extend_from_slice(&v.to_le_bytes());
        }
        w.write_all(&buf)?;
    }
    Ok(())
}

/// `n` values make whole rows of `width`.
fn check_rows(label: &str, array: &str, n: u64, width: usize) -> Result<(), DataError> {
    if width == 0 || !n.is_multiple_of(width as u64) {
        return Err(corrupt(label, array, format!("{n} values do not make rows of {width}")));
    }
    Ok(())
}

fn check_len(label: &str, array: &str, shape: &[u64], len: usize) -> Result<(), DataError> {
    if shape.iter().product::<u64>() != len as u64 {
        return Err(corrupt(
            label,
            array,
            format!("{len} values do not fill shape {}", fmt_dims(shape)),
        ));
    }
    Ok(())
}

/// Reads the arrays of an `.npz` file.
pub struct NpzReader {
    path: PathBuf,
    label: String,
    zip: ZipArchive<BufReader<File>>,
}

/// A float array of an `.npz` file left in the file and read a range of rows
/// at a time with positioned reads of its own handle: its entry must be stored
/// uncompressed (as macca and `numpy.savez` write them). The handle is opened
/// when the array is located, so a dataset replaced afterwards (macca writes a
/// new file and renames it) is not seen.
pub struct ArrayOnDisk {
    file: File,
    label: String,
    name: String,
    /// The file offset of the first value.
    start: u64,
    /// The values of a row, and all of them.
    width: usize,
    len: u64,
    shape: Vec<u64>,
    item: usize,
    big_endian: bool,
    conv: fn(&[u8], bool) -> f32,
}

impl ArrayOnDisk {
    /// The file offset of value `k` (row-major), as `numpy.memmap` would take it.
    pub fn offset_of(&self, k: usize) -> u64 {
        self.start + (k * self.item) as u64
    }

    /// Rows `first .. first + count` (of the array's width) as float32,
    /// appended to `out`; a value that is not finite is refused, naming its
    /// index, as [`crate::Dataset::load`] would.
    pub fn read_rows(&self, first: usize, count: usize, out: &mut Vec<f32>) -> Result<(), DataError> {
        let (lo, n) = (first * self.width, count * self.width);
        if (lo + n) as u64 > self.len {
            return Err(corrupt(
                &self.label,
                &self.name,
                format!("rows {first}..{} past its {} values", first + count, self.len),
            ));
        }
        let mut bytes = vec![0u8; n * self.item];
        self.file
            .read_exact_at(&mut bytes, self.start + (lo * self.item) as u64)
            .map_err(|e| corrupt(&self.label, &self.name, format!("cannot read data: {e}")))?;
        let at = out.len();
        out.extend(bytes.chunks_exact(self.item).map(|c| (self.conv)(c, self.big_endian)));
        if let Some(k) = out[at..].iter().position(|x| !x.is_finite()) {
            return Err(DataError::NonFinite {
                path: self.label.clone(),
                array: self.name.clone(),
                index: crate::dataset::unravel(lo + k, &self.shape),
                value: out[at + k] as f64,
            });
        }
        Ok(())
    }
}

impl NpzReader {
    /// Opens `path`; errors name it as `label`.
    pub fn open(path: &Path, label: &str) -> Result<Self, DataError> {
        let f = File::open(path).map_err(|e| DataError::io(label, e))?;
        let zip = ZipArchive::new(BufReader::new(f)).map_err(|e| DataError::Archive {
            path: label.to_string(),
            msg: e.to_string(),
        })?;
        Ok(NpzReader {
            path: path.to_path_buf(),
            label: label.to_string(),
            zip,
        })
    }

    /// Float array `name` (rows of `width` values) as an [`ArrayOnDisk`];
    /// `None` if the archive lacks it or its entry is compressed.
    pub fn locate_f32(&mut self, name: &str, width: usize) -> Result<Option<ArrayOnDisk>, DataError> {
        let label = self.label.clone();
        let Some((f, info)) = self.open_array(name)? else {
            return Ok(None);
        };
        if f.compression() != CompressionMethod::Stored {
            return Ok(None);
        }
        let start = f.data_start() + info.header_len;
        drop(f);
        let (item, conv) = f32_decoder(&info).map_err(|e| corrupt(&label, name, e))?;
        check_rows(&label, name, info.len(), width)?;
        let file = File::open(&self.path).map_err(|e| DataError::io(&label, e))?;
        Ok(Some(ArrayOnDisk {
            file,
            label,
            name: name.to_string(),
            start,
            width,
            len: info.len(),
            shape: info.shape.clone(),
            item,
            big_endian: info.big_endian,
            conv,
        }))
    }

    /// The file names in the archive, as stored (directory entries left out).
    pub(crate) fn entry_names(&self) -> Vec<String> {
        self.zip
            .file_names()
            .filter(|n| !n.ends_with('/'))
            .map(str::to_string)
            .collect()
    }

    /// The entries of the archive, with `.npy` removed where present (as
    /// `numpy.load` names them); directory entries are left out.
    pub fn array_names(&self) -> Vec<String> {
        self.zip
            .file_names()
            .filter(|n| !n.ends_with('/'))
            .map(|n| n.strip_suffix(".npy").unwrap_or(n).to_string())
            .collect()
    }

    fn entry(&mut self, name: &str) -> Result<Option<zip::read::ZipFile<'_, BufReader<File>>>, DataError> {
        let file = format!("{name}.npy");
        if self.zip.index_for_name(&file).is_none() {
            return Ok(None);
        }
        let label = self.label.clone();
        self.zip.by_name(&file).map(Some).map_err(|e| corrupt(&label, name, e))
    }

    /// Array `name`'s entry, past its header, and the header (checked
    /// readable); `None` if the archive has no such array.
    fn open_array(
        &mut self,
        name: &str,
    ) -> Result<Option<(zip::read::ZipFile<'_, BufReader<File>>, ArrayInfo)>, DataError> {
        let label = self.label.clone();
        let Some(mut f) = self.entry(name)? else {
            return Ok(None);
        };
        let stored = f.size();
        let info = read_info(&mut f).map_err(|e| corrupt(&label, name, format!("bad .npy header: {e}")))?;
        check_readable(&info, Some(stored), &label, name)?;
        Ok(Some((f, info)))
    }

    /// The header of array `name`, or `None` if the archive has no such array.
    pub fn info(&mut self, name: &str) -> Result<Option<ArrayInfo>, DataError> {
        Ok(self.open_array(name)?.map(|(_, info)| info))
    }

    /// Reads array `name` as float32 (float64, uint8 and bool are converted),
    /// with its header; `None` if absent.
    pub fn read_f32(&mut self, name: &str) -> Result<Option<(ArrayInfo, Vec<f32>)>, DataError> {
        self.read_with(name, body_f32)
    }

    /// Reads a uint8 or bool array `name`, with its header; `None` if absent.
    pub fn read_u8(&mut self, name: &str) -> Result<Option<(ArrayInfo, Vec<u8>)>, DataError> {
        self.read_with(name, body_u8)
    }

    /// Reads array `name` as float32 (as [`NpzReader::read_f32`]) a row of
    /// `width` values at a time, each passed to `sink` with its index, without
    /// holding the array; `None` if absent. An error of `sink` stops the read.
    pub fn read_f32_rows(
        &mut self,
        name: &str,
        width: usize,
        sink: &mut dyn FnMut(usize, &[f32]) -> Result<(), DataError>,
    ) -> Result<Option<ArrayInfo>, DataError> {
        let label = self.label.clone();
        let Some((mut f, info)) = self.open_array(name)? else {
            return Ok(None);
        };
        let cannot = |e: io::Error| corrupt(&label, name, format!("cannot read data: {e}"));
        let (item, conv) = f32_decoder(&info).map_err(cannot)?;
        check_rows(&label, name, info.len(), width)?;
        let n = info.len() as usize;
        let (big, mut bytes, mut row) = (info.big_endian, vec![0u8; width * item], Vec::with_capacity(width));
        for t in 0..n / width {
            f.read_exact(&mut bytes).map_err(cannot)?;
            row.clear();
            row.extend(bytes.chunks_exact(item).map(|c| conv(c, big)));
            sink(t, &row)?;
        }
        at_end(&mut f).map_err(cannot)?;
        Ok(Some(info))
    }

    fn read_with<T>(
        &mut self,
        name: &str,
        body: fn(&mut dyn Read, &ArrayInfo) -> io::Result<Vec<T>>,
    ) -> Result<Option<(ArrayInfo, Vec<T>)>, DataError> {
        let label = self.label.clone();
        let Some((mut f, info)) = self.open_array(name)? else {
            return Ok(None);
        };
        let data = body(&mut f, &info).map_err(|e| corrupt(&label, name, format!("cannot read data: {e}")))?;
        Ok(Some((info, data)))
    }
}

/// Writes arrays into a new `.npz` file (entries stored uncompressed).
pub struct NpzWriter {
    label: String,
    zip: ZipWriter<Guarded>,
}

/// The file under an [`NpzWriter`]. Once a write or seek of it failed (a full
/// disk), it takes everything else without writing it: the archive is then
/// garbage its caller removes, and the zip crate, which finishes an archive
/// dropped unfinished and prints to stderr when that fails, prints nothing
/// beside the one-line error the caller reports.
struct Guarded {
    file: BufWriter<File>,
    failed: bool,
    /// The position the archive's writer believes in.
    pos: u64,
}

impl Guarded {
    fn into_file(self) -> Result<File, std::io::Error> {
        if self.failed {
            return Err(std::io::Error::other("an earlier write failed"));
        }
        self.file.into_inner().map_err(|e| e.into_error())
    }
}

impl Write for Guarded {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        if self.failed {
            self.pos += buf.len() as u64;
            return Ok(buf.len());
        }
        match self.file.write(buf) {
            Ok(n) => {
                self.pos += n as u64;
                Ok(n)
            }
            Err(e) => {
                self.failed = true;
                Err(e)
            }
        }
    }

    fn flush(&mut self) -> std::io::Result<()> {
        if self.failed {
            return Ok(());
        }
        self.file.flush().inspect_err(|_| self.failed = true)
    }
}

impl Seek for Guarded {
    fn seek(&mut self, to: SeekFrom) -> std::io::Result<u64> {
        if self.failed {
            self.pos = match to {
                SeekFrom::Start(p) => p,
                SeekFrom::Current(d) | SeekFrom::End(d) => self.pos.saturating_add_signed(d),
            };
            return Ok(self.pos);
        }
        match self.file.seek(to) {
            Ok(p) => {
                self.pos = p;
                Ok(p)
            }
            Err(e) => {
                self.failed = true;
                Err(e)
            }
        }
    }
}

impl NpzWriter {
    /// Creates `path` (replacing a file there); errors name it as `label`.
    pub fn create(path: &Path, label: &str) -> Result<Self, DataError> {
        let f = File::create(path).map_err(|e| DataError::write(label, e))?;
        Ok(NpzWriter {
            label: label.to_string(),
            zip: ZipWriter::new(Guarded {
                file: BufWriter::with_capacity(1 << 20, f),
                failed: false,
                pos: 0,
            }),
        })
    }

    fn start(&mut self, name: &str, bytes: u64) -> Result<(), DataError> {
        let opts = SimpleFileOptions::default()
            .compression_method(CompressionMethod::Stored)
            .unix_permissions(0o644)
            .large_file(bytes >= u32::MAX as u64 - 1024);
        let label = self.label.clone();
        self.zip.start_file(format!("{name}.npy"), opts).map_err(|e| match e {
            zip::result::ZipError::Io(e) => DataError::write(format!("{label}: array '{name}'"), e),
            e => corrupt(&label, name, format!("cannot write: {e}")),
        })
    }

    /// Adds a float32 array (little-endian `'<f4'`).
    pub fn add_f32(&mut self, name: &str, shape: &[u64], data: &[f32]) -> Result<(), DataError> {
        check_len(&self.label, name, shape, data.len())?;
        self.start(name, data.len() as u64 * 4)?;
        let label = self.label.clone();
        write_header(&mut self.zip, "<f4", shape)
            .and_then(|_| write_f32_body(&mut self.zip, data))
            .map_err(|e| DataError::write(format!("{label}: array '{name}'"), e))
    }

    /// Adds an int64 array (little-endian `'<i8'`) of whole numbers held as
    /// float32 (action indices).
    pub fn add_i64_from_f32(&mut self, name: &str, shape: &[u64], data: &[f32]) -> Result<(), DataError> {
        check_len(&self.label, name, shape, data.len())?;
        self.start(name, data.len() as u64 * 8)?;
        let label = self.label.clone();
        write_header(&mut self.zip, "<i8", shape)
            .and_then(|_| {
                let mut buf = Vec::with_capacity(CHUNK);
                for chunk in data.chunks(CHUNK / 8) {
                    buf.clear();
                    for v in chunk {
                        buf.extend_from_slice(&(*v as i64).to_le_bytes());
                    }
                    self.zip.write_all(&buf)?;
                }
                Ok(())
            })
            .map_err(|e| DataError::write(format!("{label}: array '{name}'"), e))
    }

    /// Adds a uint8 array (`'|u1'`).
    pub fn add_u8(&mut self, name: &str, shape: &[u64], data: &[u8]) -> Result<(), DataError> {
        check_len(&self.label, name, shape, data.len())?;
        self.start(name, data.len() as u64)?;
        let label = self.label.clone();
        write_header(&mut self.zip, "|u1", shape)
            .and_then(|_| self.zip.write_all(data))
            .map_err(|e| DataError::write(format!("{label}: array '{name}'"), e))
    }

    /// Writes the zip directory and flushes the file to disk.
    pub fn finish(self) -> Result<(), DataError> {
        let label = self.label;
        let w = self.zip.finish().map_err(|e| match e {
            zip::result::ZipError::Io(e) => DataError::write(&label, e),
            e => DataError::Archive {
                path: label.clone(),
                msg: format!("cannot finish: {e}"),
            },
        })?;
        let f = w.into_file().map_err(|e| DataError::write(&label, e))?;
        f.sync_all().map_err(|e| DataError::write(&label, e))
    }
}

/// Opens a `.npy` file: its header, and a reader at its data.
fn open_npy(path: &Path, label: &str, array: &str) -> Result<(ArrayInfo, BufReader<File>), DataError> {
    let f = File::open(path).map_err(|e| DataError::io(label, e))?;
    let stored = f.metadata().map_err(|e| DataError::io(label, e))?.len();
    let mut r = BufReader::with_capacity(1 << 20, f);
    let info = read_info(&mut r).map_err(|e| corrupt(label, array, format!("bad .npy header: {e}")))?;
    check_readable(&info, Some(stored), label, array)?;
    Ok((info, r))
}

/// The header of a `.npy` file (named `array` in errors).
pub(crate) fn npy_info(path: &Path, label: &str, array: &str) -> Result<ArrayInfo, DataError> {
    open_npy(path, label, array).map(|(i, _)| i)
}

/// Reads a `.npy` file as float32 (float64, uint8 and bool are converted).
pub fn read_npy_f32(path: &Path, label: &str, array: &str) -> Result<(ArrayInfo, Vec<f32>), DataError> {
    let (info, mut r) = open_npy(path, label, array)?;
    let data = body_f32(&mut r, &info).map_err(|e| corrupt(label, array, format!("cannot read data: {e}")))?;
    Ok((info, data))
}

/// Writes a float32 `.npy` file (little-endian `'<f4'`), flushed to disk.
pub fn write_npy_f32(path: &Path, label: &str, shape: &[u64], data: &[f32]) -> Result<(), DataError> {
    check_len(label, "data", shape, data.len())?;
    let f = File::create(path).map_err(|e| DataError::write(label, e))?;
    let mut w = BufWriter::with_capacity(1 << 20, f);
    write_header(&mut w, "<f4", shape)
        .and_then(|_| write_f32_body(&mut w, data))
        .and_then(|_| w.flush())
        .map_err(|e| DataError::write(label, e))?;
    let f = w.into_inner().map_err(|e| DataError::write(label, e.into_error()))?;
    f.sync_all().map_err(|e| DataError::write(label, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_and_body_round_trip_in_memory() {
        let mut buf = Vec::new();
        write_header(&mut buf, "<f4", &[2, 3]).unwrap();
        write_f32_body(&mut buf, &[1.0, -2.5, 3.0, 0.0, f32::MIN_POSITIVE, 6.0]).unwrap();
        let mut r = &buf[..];
        let info = read_info(&mut r).unwrap();
        assert_eq!(info.shape, vec![2, 3]);
        assert_eq!(info.elem, Elem::F32);
        assert_eq!(info.header_len as usize + 24, buf.len());
        assert_eq!((info.header_len) % 16, 0, "numpy aligns data to 16 bytes at least");
        let v = body_f32(&mut r, &info).unwrap();
        assert_eq!(v, vec![1.0, -2.5, 3.0, 0.0, f32::MIN_POSITIVE, 6.0]);
    }

    #[test]
    fn big_endian_and_f64_are_converted() {
        let mut buf = Vec::new();
        write_header(&mut buf, ">f4", &[2]).unwrap();
        buf.extend_from_slice(&1.5f32.to_be_bytes());
        buf.extend_from_slice(&(-2.0f32).to_be_bytes());
        let mut r = &buf[..];
        let info = read_info(&mut r).unwrap();
        assert_eq!(body_f32(&mut r, &info).unwrap(), vec![1.5, -2.0]);

        let mut buf = Vec::new();
        write_header(&mut buf, "<f8", &[1]).unwrap();
        buf.extend_from_slice(&0.25f64.to_le_bytes());
        let mut r = &buf[..];
        let info = read_info(&mut r).unwrap();
        assert_eq!(info.dtype_name(), "float64 ('<f8')");
        assert_eq!(body_f32(&mut r, &info).unwrap(), vec![0.25]);
    }

    #[test]
    fn trailing_bytes_are_an_error() {
        let mut buf = Vec::new();
        write_header(&mut buf, "|u1", &[2]).unwrap();
        buf.extend_from_slice(&[1, 0, 7]);
        let mut r = &buf[..];
        let info = read_info(&mut r).unwrap();
        assert!(body_u8(&mut r, &info).is_err());
    }
}
