//! Helpers shared by the loader tests and the reader fuzzing.

/// A GLB container (glTF 2.0 binary): the 12-byte header, the JSON chunk (padded with spaces
/// to 4 bytes) and the BIN chunk (padded with zeros).
pub fn glb(json: impl AsRef<[u8]>, bin: &[u8]) -> Vec<u8> {
    let mut json = json.as_ref().to_vec();
    while !json.len().is_multiple_of(4) {
        json.push(b' ');
    }
    let mut bin = bin.to_vec();
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    let total = 12 + 8 + json.len() + 8 + bin.len();
    let mut out = b"glTF".to_vec();
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(json.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&json);
    out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(&bin);
    out
}
