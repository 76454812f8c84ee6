//! The gRPC codec of the `panodepth.v1` API: prost's, except that each message's buffer is sized
//! once, at the message's encoded length, before it is written.
//!
//! Why: tonic starts every message in an 8 KiB buffer and prost writes field by field, so a
//! request with two 393 KB images grew its buffer twice and the second growth copied the first
//! image again (realloc, 7–8 % of a client's CPU per request). Decoding is prost's own (its
//! buffer is already reserved at the length from the gRPC frame header), except for the status a
//! malformed message gets: prost's codec answers INTERNAL, as if the server were at fault, where a
//! body that is not a valid message of the method's type (random bytes, a wrong wire type, a
//! string that is not UTF-8) is the sender's to fix: INVALID_ARGUMENT. (tonic's `EncodeBuf` and
//! `DecodeBuf` cannot be made outside tonic, so every service test, which goes through this
//! codec on both sides, is its test.)

use std::marker::PhantomData;

use prost::Message;
use tonic::Status;
use tonic::codec::{Codec, DecodeBuf, Decoder, EncodeBuf, Encoder};

/// `build.rs` names this as the codec of every generated method (client and server).
#[derive(Debug, Clone, Copy)]
pub struct SizedCodec<T, U>(PhantomData<(T, U)>);

impl<T, U> Default for SizedCodec<T, U> {
    fn default() -> Self {
        Self(PhantomData)
    }
}

impl<T, U> Codec for SizedCodec<T, U>
where
    T: Message + Send + 'static,
    U: Message + Default + Send + 'static,
{
    type Encode = T;
    type Decode = U;
    type Encoder = SizedEncoder<T>;
    type Decoder = CheckedDecoder<U>;

    fn encoder(&mut self) -> Self::Encoder {
        SizedEncoder(PhantomData)
    }

    fn decoder(&mut self) -> Self::Decoder {
        CheckedDecoder(PhantomData)
    }
}

/// Encodes a message into a buffer reserved at its encoded length.
#[derive(Debug, Clone, Copy)]
pub struct SizedEncoder<T>(PhantomData<T>);

impl<T: Message> Encoder for SizedEncoder<T> {
    type Item = T;
    type Error = Status;

    fn encode(&mut self, item: T, buf: &mut EncodeBuf<'_>) -> Result<(), Status> {
        buf.reserve(item.encoded_len());
        // prost fails only when the buffer cannot take the message; a `BytesMut` grows instead.
        item.encode(buf).map_err(|e| Status::internal(format!("encoding a message failed: {e}")))
    }
}

/// Decodes a message with prost; a malformed one is INVALID_ARGUMENT naming the field prost
/// stopped at (its error carries the message and field path).
#[derive(Debug, Clone, Copy)]
pub struct CheckedDecoder<U>(PhantomData<U>);

impl<U: Message + Default> Decoder for CheckedDecoder<U> {
    type Item = U;
    type Error = Status;

    fn decode(&mut self, buf: &mut DecodeBuf<'_>) -> Result<Option<U>, Status> {
        U::decode(buf).map(Some).map_err(|e| {
            Status::invalid_argument(format!(
                "the message is not a valid protobuf of this method's type ({e}): encode it with the \
                 generated code of proto/panodepth/v1/depth.proto"
            ))
        })
    }
}
