//! Postcard's primitive encodings, written and read by hand so that every failure names its
//! field: unsigned LEB128 varints (canonical form only), little-endian IEEE 754 floats, bools
//! as one byte 0/1, strings and lists as a varint length then the elements.

use super::{DecodeError, EncodeError, ValueError};

/// Writes primitives into a caller-provided buffer. Never allocates.
#[derive(Debug)]
pub struct Writer<'a> {
    buf: &'a mut [u8],
    pos: usize,
}

impl<'a> Writer<'a> {
    /// A writer at the start of `buf`.
    pub fn new(buf: &'a mut [u8]) -> Self {
        Writer { buf, pos: 0 }
    }

    /// The bytes written so far.
    pub fn into_written(self) -> &'a [u8] {
        &self.buf[..self.pos]
    }

    #[inline]
    fn put(&mut self, field: &'static str, bytes: &[u8]) -> Result<(), EncodeError> {
        let end = self.pos + bytes.len();
        match self.buf.get_mut(self.pos..end) {
            Some(dst) => {
                dst.copy_from_slice(bytes);
                self.pos = end;
                Ok(())
            }
            None => Err(EncodeError::BufferTooSmall {
                field,
                capacity: self.buf.len(),
            }),
        }
    }

    /// An unsigned LEB128 varint (postcard's encoding of `u16`, `u32`, `u64`, lengths, tags).
    #[inline]
    pub fn varint(&mut self, field: &'static str, mut value: u64) -> Result<(), EncodeError> {
        let mut tmp = [0u8; 10];
        let mut n = 0;
        loop {
            let byte = (value & 0x7f) as u8;
            value >>= 7;
            if value == 0 {
                tmp[n] = byte;
                n += 1;
                break;
            }
            tmp[n] = byte | 0x80;
            n += 1;
        }
        self.put(field, &tmp[..n])
    }

    /// A fixed-size byte array, as is (postcard's `[u8; N]`: no length prefix).
    pub fn bytes(&mut self, field: &'static str, bytes: &[u8]) -> Result<(), EncodeError> {
        self.put(field, bytes)
    }

    /// A bool as one byte, 0 or 1.
    #[inline]
    pub fn bool(&mut self, field: &'static str, value: bool) -> Result<(), EncodeError> {
        self.put(field, &[u8::from(value)])
    }

    /// An `f64`, 8 bytes little-endian (the caller has checked it).
    #[inline]
    pub fn f64(&mut self, field: &'static str, value: f64) -> Result<(), EncodeError> {
        self.put(field, &value.to_le_bytes())
    }

    /// An `f32`, 4 bytes little-endian (the caller has checked it).
    #[inline]
    pub fn f32(&mut self, field: &'static str, value: f32) -> Result<(), EncodeError> {
        self.put(field, &value.to_le_bytes())
    }

    /// A fixed-size array of `f64` (no length prefix).
    #[inline]
    pub fn f64s(&mut self, field: &'static str, values: &[f64]) -> Result<(), EncodeError> {
        for v in values {
            self.f64(field, *v)?;
        }
        Ok(())
    }

    /// A fixed-size array of `f32` (no length prefix).
    #[inline]
    pub fn f32s(&mut self, field: &'static str, values: &[f32]) -> Result<(), EncodeError> {
        for v in values {
            self.f32(field, *v)?;
        }
        Ok(())
    }

    /// A list length, checked against `max`.
    pub fn len(&mut self, field: &'static str, len: usize, max: usize) -> Result<(), EncodeError> {
        if len > max {
            return Err(ValueError::TooLong {
                field,
                len: len as u64,
                max,
            }
            .into());
        }
        self.varint(field, len as u64)
    }

    /// A string: its byte length as a varint, then its UTF-8 bytes; at most `max` bytes.
    pub fn str(&mut self, field: &'static str, s: &str, max: usize) -> Result<(), EncodeError> {
        self.len(field, s.len(), max)?;
        self.put(field, s.as_bytes())
    }
}

/// Reads primitives from a byte slice, never past its end, never panicking.
#[derive(Debug)]
pub struct Reader<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    /// A reader at the start of `bytes`.
    pub fn new(bytes: &'a [u8]) -> Self {
        Reader { bytes, pos: 0 }
    }

    /// Bytes not read yet.
    pub fn remaining(&self) -> usize {
        self.bytes.len() - self.pos
    }

    #[inline]
    fn take<const N: usize>(&mut self, field: &'static str) -> Result<[u8; N], DecodeError> {
        let end = self.pos + N;
        match self.bytes.get(self.pos..end) {
            Some(src) => {
                let mut out = [0u8; N];
                out.copy_from_slice(src);
                self.pos = end;
                Ok(out)
            }
            None => Err(DecodeError::Truncated { field }),
        }
    }

    #[inline]
    fn byte(&mut self, field: &'static str) -> Result<u8, DecodeError> {
        match self.bytes.get(self.pos) {
            Some(b) => {
                self.pos += 1;
                Ok(*b)
            }
            None => Err(DecodeError::Truncated { field }),
        }
    }

    /// An unsigned LEB128 varint of at most 10 bytes in its shortest form.
    #[inline]
    pub fn varint(&mut self, field: &'static str) -> Result<u64, DecodeError> {
        let first = self.byte(field)?;
        if first < 0x80 {
            return Ok(u64::from(first));
        }
        let mut value = u64::from(first & 0x7f);
        let mut shift = 7u32;
        loop {
            let byte = self.byte(field)?;
            if shift == 63 && byte > 1 {
                return Err(DecodeError::BadVarint { field });
            }
            value |= u64::from(byte & 0x7f) << shift;
            if byte < 0x80 {
                if byte == 0 {
                    // A trailing zero group: not the shortest form.
                    return Err(DecodeError::BadVarint { field });
                }
                return Ok(value);
            }
            shift += 7;
        }
    }

    /// A varint that must fit a `u32`.
    #[inline]
    pub fn u32(&mut self, field: &'static str) -> Result<u32, DecodeError> {
        let v = self.varint(field)?;
        u32::try_from(v).map_err(|_| {
            ValueError::IntegerTooLarge {
                field,
                value: v,
                max: u64::from(u32::MAX),
            }
            .into()
        })
    }

    /// A varint that must fit a `u16`.
    #[inline]
    pub fn u16(&mut self, field: &'static str) -> Result<u16, DecodeError> {
        let v = self.varint(field)?;
        u16::try_from(v).map_err(|_| {
            ValueError::IntegerTooLarge {
                field,
                value: v,
                max: u64::from(u16::MAX),
            }
            .into()
        })
    }

    /// An enum tag (a `u32` varint); the caller maps it and reports unknown tags.
    #[inline]
    pub fn tag(&mut self, field: &'static str) -> Result<u32, DecodeError> {
        self.u32(field)
    }

    /// A bool byte, 0 or 1.
    #[inline]
    pub fn bool(&mut self, field: &'static str) -> Result<bool, DecodeError> {
        match self.byte(field)? {
            0 => Ok(false),
            1 => Ok(true),
            byte => Err(DecodeError::BadBool { field, byte }),
        }
    }

    /// A finite `f64`.
    #[inline]
    pub fn f64(&mut self, field: &'static str, index: Option<usize>) -> Result<f64, DecodeError> {
        let v = f64::from_le_bytes(self.take::<8>(field)?);
        if v.is_finite() {
            Ok(v)
        } else {
            Err(ValueError::NonFinite { field, index }.into())
        }
    }

    /// A finite `f32`.
    #[inline]
    pub fn f32(&mut self, field: &'static str, index: Option<usize>) -> Result<f32, DecodeError> {
        let v = f32::from_le_bytes(self.take::<4>(field)?);
        if v.is_finite() {
            Ok(v)
        } else {
            Err(ValueError::NonFinite { field, index }.into())
        }
    }

    /// A fixed-size array of finite `f64`. The bytes are read first and checked together,
    /// so the common case (all finite) costs one pass without a branch per element.
    #[inline]
    pub fn f64s<const N: usize>(&mut self, field: &'static str) -> Result<[f64; N], DecodeError> {
        self.finite_floats(field, f64::from_le_bytes, f64::is_finite)
    }

    /// A fixed-size array of finite `f32`, read and checked as [`Reader::f64s`].
    #[inline]
    pub fn f32s<const N: usize>(&mut self, field: &'static str) -> Result<[f32; N], DecodeError> {
        self.finite_floats(field, f32::from_le_bytes, f32::is_finite)
    }

    /// `N` floats of `B` bytes each, then one check that all are finite (the element that is
    /// not is looked for only on failure).
    #[inline(always)]
    fn finite_floats<T: Copy + Default, const N: usize, const B: usize>(
        &mut self,
        field: &'static str,
        from_le: fn([u8; B]) -> T,
        finite: fn(T) -> bool,
    ) -> Result<[T; N], DecodeError> {
        let mut out = [T::default(); N];
        for slot in out.iter_mut() {
            *slot = from_le(self.take::<B>(field)?);
        }
        match out.iter().position(|v| !finite(*v)) {
            None => Ok(out),
            Some(index) => Err(ValueError::NonFinite {
                field,
                index: Some(index),
            }
            .into()),
        }
    }

    /// A fixed-size byte array (no length prefix).
    pub fn bytes<const N: usize>(&mut self, field: &'static str) -> Result<[u8; N], DecodeError> {
        self.take::<N>(field)
    }

    /// A list length of at most `max`.
    pub fn len(&mut self, field: &'static str, max: usize) -> Result<usize, DecodeError> {
        let len = self.varint(field)?;
        if len > max as u64 {
            return Err(ValueError::TooLong { field, len, max }.into());
        }
        Ok(len as usize)
    }

    /// A UTF-8 string of at most `max` bytes.
    pub fn str(&mut self, field: &'static str, max: usize) -> Result<&'a str, DecodeError> {
        let len = self.len(field, max)?;
        let end = self.pos + len;
        let bytes = self
            .bytes
            .get(self.pos..end)
            .ok_or(DecodeError::Truncated { field })?;
        self.pos = end;
        core::str::from_utf8(bytes).map_err(|_| DecodeError::BadUtf8 { field })
    }
}
