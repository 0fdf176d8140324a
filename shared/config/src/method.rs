//! The methods of the paper's comparison, selectable as `--method` (appendix "Baseline
//! Implementations"): how the base policy is sampled under the delay, which observation the
//! edit and the critic's selection see, and whether anything is fine-tuned.

use std::fmt;
use std::str::FromStr;

use anyhow::{Result, bail};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// The pretrained policy, no fine-tuning, naive execution (stale observation, no prefix).
    Bc,
    /// The pretrained policy with prefix inpainting (the paper's "SFT w/ RTC").
    BcRtcPrefix,
    /// The pretrained policy with inference-time guided inpainting (Black et al. 2025).
    Rtc,
    /// Delay-unaware EXPO-FT: trained and acting as if d = 0 (no prefix, edit and selection on
    /// the base policy's stale observation) while the delay applies.
    ExpoFt,
    /// EXPO-FT with prefix inpainting; edit and selection see the base policy's delayed
    /// observation.
    ExpoFtRtc,
    /// Real-Time EXPO-FT: prefix inpainting, edit and selection on the latest observation.
    RtExpoFt,
    /// DSRL: SAC in the frozen base policy's noise space (one noise vector, `M tanh(u)`, tiled
    /// over the horizon; critic Q(s, eps)), naive replanning under the delay.
    Dsrl,
    /// DSRL with prefix inpainting (the noise acts on the postfix only).
    DsrlRtc,
    /// RLPD: SAC from scratch, a tanh-Gaussian single-step policy queried every control step
    /// at zero delay; half of every critic batch from the demonstrations.
    Rlpd,
}

impl Method {
    pub const ALL: [Method; 9] = [
        Self::Bc,
        Self::BcRtcPrefix,
        Self::Rtc,
        Self::ExpoFt,
        Self::ExpoFtRtc,
        Self::RtExpoFt,
        Self::Dsrl,
        Self::DsrlRtc,
        Self::Rlpd,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Self::Bc => "bc",
            Self::BcRtcPrefix => "bc-rtc-prefix",
            Self::Rtc => "rtc",
            Self::ExpoFt => "expo-ft",
            Self::ExpoFtRtc => "expo-ft-rtc",
            Self::RtExpoFt => "rt-expo-ft",
            Self::Dsrl => "dsrl",
            Self::DsrlRtc => "dsrl-rtc",
            Self::Rlpd => "rlpd",
        }
    }

    /// Fine-tuned online by the learner (the others evaluate the pretrained checkpoint).
    pub fn learns(self) -> bool {
        !matches!(self, Self::Bc | Self::BcRtcPrefix | Self::Rtc)
    }

    /// Acts in the base policy's noise space (DSRL): the base policy stays frozen and a noise
    /// policy picks the noise it integrates from; no edits, no selection.
    pub fn noise_space(self) -> bool {
        matches!(self, Self::Dsrl | Self::DsrlRtc)
    }

    /// Acts every control step with its own policy at zero delay (RLPD; no base policy).
    pub fn per_step(self) -> bool {
        self == Self::Rlpd
    }

    /// The base policy is conditioned on the in-flight actions as a clean prefix (sampling,
    /// backups and BC); otherwise it samples from the stale observation alone and BC targets
    /// the whole chunk (d = 0).
    pub fn prefix(self) -> bool {
        matches!(
            self,
            Self::BcRtcPrefix | Self::ExpoFtRtc | Self::RtExpoFt | Self::DsrlRtc
        )
    }

    /// The edit and the selection see the latest observation (else the observation the base
    /// policy's request was made from, d steps old).
    pub fn acts_on_latest(self) -> bool {
        matches!(self, Self::RtExpoFt | Self::Rlpd)
    }

    /// The execution mode of `rtexpo eval` a non-learning method is (`naive`, `rtc-prefix`,
    /// `rtc-guided`).
    pub fn eval_mode(self) -> Option<&'static str> {
        match self {
            Self::Bc => Some("naive"),
            Self::BcRtcPrefix => Some("rtc-prefix"),
            Self::Rtc => Some("rtc-guided"),
            _ => None,
        }
    }
}

impl fmt::Display for Method {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Method {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Self> {
        match Self::ALL.iter().find(|m| m.name() == s) {
            Some(m) => Ok(*m),
            None => {
                let known: Vec<_> = Self::ALL.iter().map(|m| m.name()).collect();
                bail!("unknown method '{s}' (known: {})", known.join(", "))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_unknown_ones_are_listed() {
        for m in Method::ALL {
            assert_eq!(m.name().parse::<Method>().unwrap(), m);
            assert_eq!(m.eval_mode().is_some(), !m.learns(), "{m}");
        }
        let e = "sac".parse::<Method>().unwrap_err().to_string();
        assert!(
            e.contains("unknown method 'sac'") && e.contains("rt-expo-ft"),
            "{e}"
        );
    }
}
