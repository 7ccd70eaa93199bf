//! The arithmetic of inference (`model.precision`): fp32 everywhere, or bf16 operands with fp32
//! accumulation for the per-step products of stateless inference on CPUs with AMX tiles
//! ([`super::amx`]).
//!
//! What bf16 changes: the recurrent product `h · W_hhᵀ` of every window step (and, with more than
//! one layer, each deeper layer's input projection) rounds both operands to bf16 (8 significant
//! bits) and sums in fp32. Everything else stays fp32: the shared input projection of the first
//! encoder layer, the latent heads, the decoder's input from z, the output layer, the gate
//! nonlinearities and the recurrent state itself. The stateful pass (a matrix-vector product per
//! step, where tiles of 16 rows would be mostly empty) and training always run fp32.

crate::string_enum!(
    /// The `model.precision` setting.
    Precision {
        /// fp32 everywhere (the reference path, on every CPU).
        Fp32 => "fp32",
        /// bf16 products on AMX where the CPU has them; fp32 where it has not (with a warning).
        Bf16 => "bf16",
        /// bf16 where the CPU has AMX-BF16, fp32 elsewhere, silently.
        Auto => "auto",
    }
);

crate::string_enum!(
    /// The arithmetic a pass actually runs with, once [`Precision`] met this CPU.
    Arithmetic {
        /// fp32 operands and sums.
        Fp32 => "fp32",
        /// bf16 operands on AMX tiles, fp32 sums.
        Bf16 => "bf16",
    }
);

impl Precision {
    /// The arithmetic on this machine ([`super::amx::available`]).
    pub fn resolve(self) -> Arithmetic {
        self.resolve_for(super::amx::available())
    }

    /// The arithmetic on a CPU that has (or lacks) usable AMX-BF16.
    pub fn resolve_for(self, amx: bool) -> Arithmetic {
        match self {
            Precision::Fp32 => Arithmetic::Fp32,
            Precision::Bf16 | Precision::Auto if amx => Arithmetic::Bf16,
            Precision::Bf16 | Precision::Auto => Arithmetic::Fp32,
        }
    }

    /// Why this setting runs fp32 here though it asked for bf16, for a one-line warning; `None`
    /// when it runs as asked (or `auto` fell back, which is its documented behaviour).
    pub fn fallback_note(self) -> Option<&'static str> {
        (self == Precision::Bf16 && self.resolve() == Arithmetic::Fp32).then_some(
            "model.precision = \"bf16\" but this CPU (or CHECKUP_NO_AMX) has no usable AMX-BF16: running fp32",
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_setting_falls_back_to_fp32_without_amx() {
        for p in Precision::ALL {
            assert_eq!(p.resolve_for(false), Arithmetic::Fp32, "{p}");
        }
        assert_eq!(Precision::Fp32.resolve_for(true), Arithmetic::Fp32);
        assert_eq!(Precision::Bf16.resolve_for(true), Arithmetic::Bf16);
        assert_eq!(Precision::Auto.resolve_for(true), Arithmetic::Bf16);
        assert_eq!("bf16".parse::<Precision>(), Ok(Precision::Bf16));
        assert!("fp16".parse::<Precision>().is_err());
    }
}
