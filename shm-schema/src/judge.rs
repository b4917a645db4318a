//! Judge request–response messages. The request carries the JSON of `sim::JudgeContext`,
//! the response the JSON of `sim::Verdict`; this crate treats both as opaque bytes and has
//! exactly one encode and one decode entry point per message.

use iceoryx2::active_request::ActiveRequest;
use iceoryx2::pending_response::PendingResponse;
use iceoryx2::port::client::Client;
use iceoryx2::prelude::*;
use iceoryx2::response::Response;

use crate::{Ipc, LAYOUT_VERSION};

/// Header of one judge request; the payload is `json_len` bytes of JSON.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("askact.JudgeRequestHeader.v3")]
#[repr(C)]
pub struct JudgeRequestHeader {
    pub layout_version: u32,
    pub actor_id: u32,
    pub env_id: u32,
    pub json_len: u32,
    pub actor_instance: u64,
    pub episode_id: u64,
    pub step: u64,
    /// Unique per actor instance; the response echoes it.
    pub request_id: u64,
    pub sent_ns: u64,
}

impl Default for JudgeRequestHeader {
    fn default() -> Self {
        JudgeRequestHeader {
            layout_version: LAYOUT_VERSION,
            actor_id: 0,
            env_id: 0,
            json_len: 0,
            actor_instance: 0,
            episode_id: 0,
            step: 0,
            request_id: 0,
            sent_ns: 0,
        }
    }
}

const _: () = assert!(std::mem::size_of::<JudgeRequestHeader>() == 56);

/// Bits of [`JudgeResponseHeader::flags`].
pub mod judge_flags {
    /// The configured judge failed or timed out; the oracle answered instead.
    pub const FALLBACK: u32 = 1 << 0;
}

/// Header of one judge response; the payload is `json_len` bytes of JSON.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("askact.JudgeResponseHeader.v3")]
#[repr(C)]
pub struct JudgeResponseHeader {
    pub layout_version: u32,
    pub actor_id: u32,
    pub env_id: u32,
    pub json_len: u32,
    pub flags: u32,
    pub reserved: u32,
    pub actor_instance: u64,
    pub episode_id: u64,
    pub step: u64,
    pub request_id: u64,
    /// Time the broker spent judging, request receipt to response send.
    pub latency_us: u64,
}

impl Default for JudgeResponseHeader {
    fn default() -> Self {
        JudgeResponseHeader {
            layout_version: LAYOUT_VERSION,
            actor_id: 0,
            env_id: 0,
            json_len: 0,
            flags: 0,
            reserved: 0,
            actor_instance: 0,
            episode_id: 0,
            step: 0,
            request_id: 0,
            latency_us: 0,
        }
    }
}

const _: () = assert!(std::mem::size_of::<JudgeResponseHeader>() == 64);

impl JudgeResponseHeader {
    /// A response header answering `request` (ids echoed).
    pub fn answering(request: &JudgeRequestHeader) -> JudgeResponseHeader {
        JudgeResponseHeader {
            actor_id: request.actor_id,
            env_id: request.env_id,
            actor_instance: request.actor_instance,
            episode_id: request.episode_id,
            step: request.step,
            request_id: request.request_id,
            ..Default::default()
        }
    }
}

pub type JudgeClient = Client<Ipc, [u8], JudgeRequestHeader, [u8], JudgeResponseHeader>;
pub type JudgeServer =
    iceoryx2::port::server::Server<Ipc, [u8], JudgeRequestHeader, [u8], JudgeResponseHeader>;
pub type JudgePending = PendingResponse<Ipc, [u8], JudgeRequestHeader, [u8], JudgeResponseHeader>;
pub type JudgeActiveRequest =
    ActiveRequest<Ipc, [u8], JudgeRequestHeader, [u8], JudgeResponseHeader>;
pub type JudgeResponse = Response<Ipc, [u8], JudgeResponseHeader>;

#[derive(Debug, thiserror::Error)]
pub enum JudgeEncodeError {
    #[error("judge JSON of {len} bytes does not fit the u32 length field")]
    TooLarge { len: usize },
    #[error("could not loan a judge message of {len} bytes: {reason}")]
    Loan { len: usize, reason: String },
    #[error("could not send the judge message: {reason}")]
    Send { reason: String },
}

#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum JudgeDecodeError {
    #[error("judge message has layout version {found}, this process speaks {expected}")]
    LayoutMismatch { found: u32, expected: u32 },
    #[error("judge message header says {header_len} JSON bytes but carries {payload_len}")]
    LengthMismatch {
        header_len: usize,
        payload_len: usize,
    },
}

fn json_len(json: &[u8]) -> Result<u32, JudgeEncodeError> {
    u32::try_from(json.len()).map_err(|_| JudgeEncodeError::TooLarge { len: json.len() })
}

/// Sends one judge request (the JSON of a `sim::JudgeContext`).
pub fn encode_judge_request(
    client: &JudgeClient,
    mut header: JudgeRequestHeader,
    context_json: &[u8],
) -> Result<JudgePending, JudgeEncodeError> {
    header.layout_version = LAYOUT_VERSION;
    header.json_len = json_len(context_json)?;
    let mut request = client
        .loan_slice_uninit(context_json.len())
        .map_err(|err| JudgeEncodeError::Loan {
            len: context_json.len(),
            reason: err.to_string(),
        })?;
    *request.user_header_mut() = header;
    // A copy by design: the context is small and already serialised.
    let request = request.write_from_slice(context_json);
    request.send().map_err(|err| JudgeEncodeError::Send {
        reason: format!("{err:?}"),
    })
}

fn check(version: u32, header_len: u32, payload_len: usize) -> Result<(), JudgeDecodeError> {
    if version != LAYOUT_VERSION {
        return Err(JudgeDecodeError::LayoutMismatch {
            found: version,
            expected: LAYOUT_VERSION,
        });
    }
    if header_len as usize != payload_len {
        return Err(JudgeDecodeError::LengthMismatch {
            header_len: header_len as usize,
            payload_len,
        });
    }
    Ok(())
}

/// Validates a received judge request; returns its header and context JSON.
pub fn decode_judge_request(
    request: &JudgeActiveRequest,
) -> Result<(&JudgeRequestHeader, &[u8]), JudgeDecodeError> {
    let header = request.user_header();
    let json = request.payload();
    check(header.layout_version, header.json_len, json.len())?;
    Ok((header, json))
}

/// Sends the response (the JSON of a `sim::Verdict`) to an active request.
pub fn encode_judge_response(
    request: &JudgeActiveRequest,
    mut header: JudgeResponseHeader,
    verdict_json: &[u8],
) -> Result<(), JudgeEncodeError> {
    header.layout_version = LAYOUT_VERSION;
    header.json_len = json_len(verdict_json)?;
    let mut response = request
        .loan_slice_uninit(verdict_json.len())
        .map_err(|err| JudgeEncodeError::Loan {
            len: verdict_json.len(),
            reason: err.to_string(),
        })?;
    *response.user_header_mut() = header;
    let response = response.write_from_slice(verdict_json);
    response.send().map_err(|err| JudgeEncodeError::Send {
        reason: format!("{err:?}"),
    })
}

/// Validates a received judge response; returns its header and verdict JSON.
pub fn decode_judge_response(
    response: &JudgeResponse,
) -> Result<(&JudgeResponseHeader, &[u8]), JudgeDecodeError> {
    let header = response.user_header();
    let json = response.payload();
    check(header.layout_version, header.json_len, json.len())?;
    Ok((header, json))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn check_rejects_version_and_length() {
        assert_eq!(
            check(LAYOUT_VERSION + 1, 3, 3),
            Err(JudgeDecodeError::LayoutMismatch {
                found: LAYOUT_VERSION + 1,
                expected: LAYOUT_VERSION
            })
        );
        assert!(matches!(
            check(LAYOUT_VERSION, 4, 3),
            Err(JudgeDecodeError::LengthMismatch { .. })
        ));
        check(LAYOUT_VERSION, 3, 3).unwrap();
    }
}
