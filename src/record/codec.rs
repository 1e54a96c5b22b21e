//! The one place bincode is named: the binary codec of the input log and of the
//! socket baseline of `swarmloc bench ipc`. Swap the codec here and nowhere else.

use serde::Serialize;
use serde::de::DeserializeOwned;

/// bincode 2's standard configuration (little-endian, variable-length integers).
fn config() -> impl bincode::config::Config {
    bincode::config::standard()
}

/// Encodes `value` and appends it to `out`.
pub fn encode_into<T: Serialize>(value: &T, out: &mut Vec<u8>) {
    bincode::serde::encode_into_std_write(value, out, config()).expect("encoding into memory cannot fail");
}

pub fn encode<T: Serialize>(value: &T) -> Vec<u8> {
    let mut out = Vec::new();
    encode_into(value, &mut out);
    out
}

/// Decodes one value from the front of `bytes`: the value and its length. bincode
/// refuses, before allocating, any length that would take the value past `LIMIT`
/// bytes, so corrupted input cannot make it allocate more than that.
pub fn decode<T: DeserializeOwned, const LIMIT: usize>(bytes: &[u8]) -> Result<(T, usize), String> {
    let config = bincode::config::standard().with_limit::<LIMIT>();
    bincode::serde::decode_from_slice(bytes, config).map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_huge_claimed_length_is_refused_without_allocating_it() {
        // Varint tag 253 announces a u64 length: 2^60 values.
        let mut bytes = vec![253u8];
        bytes.extend_from_slice(&(1u64 << 60).to_le_bytes());
        // An error (here: the data ends long before), and no attempt to allocate 2^63 bytes.
        assert!(super::decode::<Vec<f64>, 1024>(&bytes).is_err());
        // With the data there, the limit refuses it.
        bytes.truncate(1);
        bytes.push(200);
        bytes.extend(std::iter::repeat_n(0u8, 200 * 8));
        let e = super::decode::<Vec<f64>, 1024>(&bytes).unwrap_err();
        assert!(e.to_lowercase().contains("limit"), "{e}");
    }

    #[test]
    fn values_round_trip() {
        let v = vec![1.5f64, -2.0, f64::MAX];
        let bytes = super::encode(&v);
        assert_eq!(super::decode::<Vec<f64>, 1024>(&bytes).unwrap(), (v, bytes.len()));
    }
}
