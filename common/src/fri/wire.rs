//! Protobuf wire primitives over borrowed buffers: no allocation, no panics.

use super::FriError;

pub(super) const VARINT: u8 = 0;
pub(super) const FIXED64: u8 = 1;
pub(super) const LEN: u8 = 2;
const START_GROUP: u8 = 3;
const END_GROUP: u8 = 4;
const FIXED32: u8 = 5;

/// Deprecated groups may still appear as unknown fields; bound their nesting so
/// hostile input cannot exhaust the stack.
const MAX_GROUP_DEPTH: u32 = 16;

fn invalid(reason: &'static str) -> FriError {
    FriError::InvalidProtobuf { reason }
}

fn wrong_wire_type() -> FriError {
    invalid("wire type does not match the field's type")
}

/// Consumes one message's bytes from the front.
pub(super) struct Reader<'a> {
    buf: &'a [u8],
}

impl<'a> Reader<'a> {
    pub(super) fn new(buf: &'a [u8]) -> Self {
        Self { buf }
    }

    pub(super) fn is_empty(&self) -> bool {
        self.buf.is_empty()
    }

    fn byte(&mut self) -> Result<u8, FriError> {
        let (&byte, rest) = self.buf.split_first().ok_or(FriError::Truncated)?;
        self.buf = rest;
        Ok(byte)
    }

    fn take(&mut self, len: usize) -> Result<&'a [u8], FriError> {
        if len > self.buf.len() {
            return Err(FriError::Truncated);
        }
        let (head, rest) = self.buf.split_at(len);
        self.buf = rest;
        Ok(head)
    }

    fn varint(&mut self) -> Result<u64, FriError> {
        let mut value = 0u64;
        let mut shift = 0;
        loop {
            let byte = self.byte()?;
            if shift == 63 && byte > 1 {
                return Err(invalid("varint overflows 64 bits"));
            }
            value |= u64::from(byte & 0x7f) << shift;
            if byte & 0x80 == 0 {
                return Ok(value);
            }
            shift += 7;
        }
    }

    /// The next field's number and wire type.
    pub(super) fn key(&mut self) -> Result<(u32, u8), FriError> {
        let key = u32::try_from(self.varint()?).map_err(|_| invalid("key exceeds 32 bits"))?;
        let wire_type = (key & 7) as u8;
        let field = key >> 3;
        if field == 0 {
            return Err(invalid("field number 0"));
        }
        if wire_type > FIXED32 {
            return Err(invalid("unknown wire type"));
        }
        Ok((field, wire_type))
    }

    pub(super) fn uint64(&mut self, wire_type: u8) -> Result<u64, FriError> {
        if wire_type != VARINT {
            return Err(wrong_wire_type());
        }
        self.varint()
    }

    /// protobuf's `uint32` keeps the low 32 bits of a longer varint.
    pub(super) fn uint32(&mut self, wire_type: u8) -> Result<u32, FriError> {
        Ok(self.uint64(wire_type)? as u32)
    }

    /// `int32` and enums: negative values arrive sign-extended to 64 bits.
    pub(super) fn int32(&mut self, wire_type: u8) -> Result<i32, FriError> {
        Ok(self.uint64(wire_type)? as i32)
    }

    pub(super) fn enumeration<E: TryFrom<i32, Error = FriError>>(
        &mut self,
        wire_type: u8,
    ) -> Result<E, FriError> {
        E::try_from(self.int32(wire_type)?)
    }

    /// Every value of one occurrence of a repeated enum, packed or not.
    pub(super) fn repeated_enum<E: TryFrom<i32, Error = FriError>>(
        &mut self,
        wire_type: u8,
        mut push: impl FnMut(E),
    ) -> Result<(), FriError> {
        if wire_type == LEN {
            let mut packed = Reader::new(self.bytes(LEN)?);
            while !packed.is_empty() {
                push(packed.enumeration(VARINT)?);
            }
            Ok(())
        } else {
            push(self.enumeration(wire_type)?);
            Ok(())
        }
    }

    pub(super) fn double(&mut self, wire_type: u8) -> Result<f64, FriError> {
        if wire_type != FIXED64 {
            return Err(wrong_wire_type());
        }
        let bytes = self.take(8)?;
        let mut raw = [0; 8];
        raw.copy_from_slice(bytes);
        Ok(f64::from_le_bytes(raw))
    }

    /// Every value of one occurrence of a repeated double, packed or not.
    pub(super) fn repeated_double(
        &mut self,
        wire_type: u8,
        mut push: impl FnMut(f64),
    ) -> Result<(), FriError> {
        if wire_type == LEN {
            let packed = self.bytes(LEN)?;
            if packed.len() % 8 != 0 {
                return Err(invalid("packed doubles not a multiple of 8 bytes"));
            }
            for chunk in packed.chunks_exact(8) {
                let mut raw = [0; 8];
                raw.copy_from_slice(chunk);
                push(f64::from_le_bytes(raw));
            }
            Ok(())
        } else {
            push(self.double(wire_type)?);
            Ok(())
        }
    }

    pub(super) fn bytes(&mut self, wire_type: u8) -> Result<&'a [u8], FriError> {
        if wire_type != LEN {
            return Err(wrong_wire_type());
        }
        let len = usize::try_from(self.varint()?).map_err(|_| FriError::Truncated)?;
        self.take(len)
    }

    pub(super) fn string(&mut self, wire_type: u8) -> Result<&'a str, FriError> {
        std::str::from_utf8(self.bytes(wire_type)?).map_err(|_| invalid("string is not UTF-8"))
    }

    /// Skips a field this schema does not know.
    pub(super) fn skip(&mut self, field: u32, wire_type: u8) -> Result<(), FriError> {
        self.skip_nested(field, wire_type, 0)
    }

    fn skip_nested(&mut self, field: u32, wire_type: u8, depth: u32) -> Result<(), FriError> {
        match wire_type {
            VARINT => self.varint().map(drop),
            FIXED64 => self.take(8).map(drop),
            LEN => self.bytes(LEN).map(drop),
            FIXED32 => self.take(4).map(drop),
            START_GROUP => {
                if depth >= MAX_GROUP_DEPTH {
                    return Err(invalid("groups nested too deeply"));
                }
                loop {
                    let (inner, inner_type) = self.key()?;
                    if inner_type == END_GROUP {
                        return if inner == field {
                            Ok(())
                        } else {
                            Err(invalid("group ends with the wrong field number"))
                        };
                    }
                    self.skip_nested(inner, inner_type, depth + 1)?;
                }
            }
            _ => Err(invalid("end of a group that was never started")),
        }
    }
}

/// Appends fields to a borrowed buffer whose length is the capacity.
pub(super) struct Writer<'a> {
    buf: &'a mut [u8],
    pos: usize,
}

impl<'a> Writer<'a> {
    /// `buf` must be shorter than 16384 bytes (FRI datagrams are ≤ 1500), so every
    /// nested length fits a two-byte varint.
    pub(super) fn new(buf: &'a mut [u8]) -> Self {
        Self { buf, pos: 0 }
    }

    pub(super) fn written(&self) -> usize {
        self.pos
    }

    fn byte(&mut self, byte: u8) -> Result<(), FriError> {
        let capacity = self.buf.len();
        let slot = self
            .buf
            .get_mut(self.pos)
            .ok_or(FriError::EncodeOverflow { capacity })?;
        *slot = byte;
        self.pos += 1;
        Ok(())
    }

    fn varint(&mut self, mut value: u64) -> Result<(), FriError> {
        while value >= 0x80 {
            self.byte((value as u8) | 0x80)?;
            value >>= 7;
        }
        self.byte(value as u8)
    }

    fn key(&mut self, field: u32, wire_type: u8) -> Result<(), FriError> {
        self.varint(u64::from(field << 3 | u32::from(wire_type)))
    }

    pub(super) fn uint64(&mut self, field: u32, value: u64) -> Result<(), FriError> {
        self.key(field, VARINT)?;
        self.varint(value)
    }

    pub(super) fn uint32(&mut self, field: u32, value: u32) -> Result<(), FriError> {
        self.uint64(field, u64::from(value))
    }

    /// `int32` and enums: negative values go out sign-extended, as protobuf requires.
    pub(super) fn int32(&mut self, field: u32, value: i32) -> Result<(), FriError> {
        self.uint64(field, i64::from(value) as u64)
    }

    /// Rejects NaN and infinities: the controller must never be sent one.
    pub(super) fn double(
        &mut self,
        field: u32,
        value: f64,
        name: &'static str,
    ) -> Result<(), FriError> {
        if !value.is_finite() {
            return Err(FriError::NonFinite { field: name });
        }
        self.key(field, FIXED64)?;
        for byte in value.to_le_bytes() {
            self.byte(byte)?;
        }
        Ok(())
    }

    /// Unpacked, one key per value, as KUKA's SDK writes repeated doubles.
    pub(super) fn repeated_double(
        &mut self,
        field: u32,
        values: &[f64],
        name: &'static str,
    ) -> Result<(), FriError> {
        values
            .iter()
            .try_for_each(|&value| self.double(field, value, name))
    }

    pub(super) fn string(&mut self, field: u32, value: &str) -> Result<(), FriError> {
        self.key(field, LEN)?;
        self.varint(value.len() as u64)?;
        value.bytes().try_for_each(|byte| self.byte(byte))
    }

    /// Writes a length-delimited submessage whose body `write` produces. One length
    /// byte is reserved; a body of 128 bytes or more is shifted by one to make room
    /// for the second, which saves computing every size twice.
    pub(super) fn message(
        &mut self,
        field: u32,
        write: impl FnOnce(&mut Self) -> Result<(), FriError>,
    ) -> Result<(), FriError> {
        self.key(field, LEN)?;
        let len_at = self.pos;
        self.byte(0)?;
        let start = self.pos;
        write(self)?;
        let len = self.pos - start;
        if len < 0x80 {
            self.buf[len_at] = len as u8;
        } else {
            self.byte(0)?;
            self.buf.copy_within(start..start + len, start + 1);
            self.buf[len_at] = (len as u8) | 0x80;
            self.buf[len_at + 1] = (len >> 7) as u8;
        }
        Ok(())
    }
}
