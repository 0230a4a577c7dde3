//! Token secrets: 32 random bytes from the OS shown once as `lm_<base64url>`, stored only as their
//! SHA-256. A 256-bit random secret cannot be guessed, so a fast hash is enough (no slow KDF).
//! [`TokenHash`] has no `PartialEq`: the only way to compare two is `subtle`'s constant-time
//! `ct_eq`, so no comparison can exit early on the first differing byte.

use std::fmt;

use base64::Engine;
use base64::engine::general_purpose::URL_SAFE_NO_PAD;
use sha2::{Digest, Sha256};
use subtle::{Choice, ConstantTimeEq};

/// The prefix of secrets the server generates (tells a lifemap token from others in a leak scan).
pub const PREFIX: &str = "lm_";

/// Random bytes in a generated secret.
pub const SECRET_BYTES: usize = 32;

/// A secret as the client sends it. `Debug` never shows it.
pub struct Secret(String);

impl Secret {
    /// A fresh secret from the operating system's random source.
    pub fn generate() -> std::io::Result<Secret> {
        let mut bytes = [0u8; SECRET_BYTES];
        getrandom::fill(&mut bytes)
            .map_err(|e| std::io::Error::other(format!("the OS random source failed: {e}")))?;
        Ok(Secret(format!("{PREFIX}{}", URL_SAFE_NO_PAD.encode(bytes))))
    }

    /// The secret's text, to show once (or send).
    pub fn expose(&self) -> &str {
        &self.0
    }

    pub fn hash(&self) -> TokenHash {
        TokenHash::of(&self.0)
    }
}

impl fmt::Debug for Secret {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("Secret(<redacted>)")
    }
}

/// The SHA-256 of a secret's text: what is stored and looked up.
#[derive(Clone, Copy)]
pub struct TokenHash(pub [u8; 32]);

impl TokenHash {
    pub fn of(secret: &str) -> TokenHash {
        let mut hash = [0u8; 32];
        hash.copy_from_slice(&Sha256::digest(secret.as_bytes()));
        TokenHash(hash)
    }

    pub fn from_slice(bytes: &[u8]) -> Option<TokenHash> {
        Some(TokenHash(bytes.try_into().ok()?))
    }
}

impl ConstantTimeEq for TokenHash {
    fn ct_eq(&self, other: &TokenHash) -> Choice {
        self.0[..].ct_eq(&other.0[..])
    }
}

impl fmt::Debug for TokenHash {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("TokenHash(..)")
    }
}

/// Whether `presented` hashes to `expected`, in time independent of where they differ.
pub fn matches(presented: &TokenHash, expected: &TokenHash) -> bool {
    bool::from(presented.ct_eq(expected))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn generated_secrets_are_256_random_bits_in_base64url() {
        let a = Secret::generate().expect("os random");
        let b = Secret::generate().expect("os random");
        let text = a.expose();
        assert!(text.starts_with(PREFIX));
        let raw = URL_SAFE_NO_PAD.decode(&text[PREFIX.len()..]).expect("base64url");
        assert_eq!(raw.len(), SECRET_BYTES);
        assert_ne!(a.expose(), b.expose());
        assert!(!format!("{a:?}").contains(&text[PREFIX.len()..]));
    }

    /// By construction: the comparison is `subtle`'s `ct_eq` over all 32 bytes (the only
    /// comparison `TokenHash` has). It must still answer right for a difference anywhere.
    #[test]
    fn comparison_is_subtles_constant_time_eq_and_exact() {
        fn constant_time<T: ConstantTimeEq>(a: &T, b: &T) -> bool {
            bool::from(a.ct_eq(b))
        }
        let h = TokenHash::of("lm_example");
        assert!(matches(&h, &TokenHash::of("lm_example")));
        assert!(constant_time(&h, &h));
        for at in [0, 15, 31] {
            let mut other = h;
            other.0[at] ^= 1;
            assert!(!matches(&h, &other), "a difference in byte {at}");
            assert_eq!(matches(&h, &other), constant_time(&h, &other));
        }
        assert!(!matches(&h, &TokenHash::of("lm_exampl")));
        // The stored form is SHA-256 of the secret's text (known answer for "abc").
        let abc = TokenHash::of("abc");
        assert_eq!(abc.0[..4], [0xba, 0x78, 0x16, 0xbf]);
        assert!(TokenHash::from_slice(&[0; 31]).is_none());
    }
}
