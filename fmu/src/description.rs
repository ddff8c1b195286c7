//! `modelDescription.xml` for FMI 2.0 and FMI 3.0 co-simulation.

use crate::vars::{Causality, VarDef, VarType, Variables};
use std::fmt::Write;

/// The FMI version of an FMU.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FmiVersion {
    /// FMI 2.0.
    V2,
    /// FMI 3.0.
    V3,
}

impl FmiVersion {
    /// From the number given on the command line (2 or 3).
    pub fn from_major(n: u32) -> Option<Self> {
        match n {
            2 => Some(Self::V2),
            3 => Some(Self::V3),
            _ => None,
        }
    }

    /// The platform folder under `binaries/` for Linux on x86-64.
    pub fn platform_dir(self) -> &'static str {
        match self {
            Self::V2 => "linux64",
            Self::V3 => "x86_64-linux",
        }
    }

    /// `fmiVersion` in the XML.
    pub fn attr(self) -> &'static str {
        match self {
            Self::V2 => "2.0",
            Self::V3 => "3.0",
        }
    }
}

/// What the description says besides the variables.
#[derive(Debug, Clone)]
pub struct Header {
    /// `modelName`.
    pub model_name: String,
    /// `modelIdentifier` (the shared object's file stem).
    pub model_identifier: String,
    /// GUID (FMI 2) / instantiation token (FMI 3).
    pub token: String,
    /// `description`.
    pub description: String,
    /// `generationTool`.
    pub generation_tool: String,
}

/// Escapes text for an XML attribute.
pub fn xml_escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&apos;"),
            c if (c as u32) < 0x20 => out.push(' '),
            c => out.push(c),
        }
    }
    out
}

/// A number as the XML wants it (shortest exact form; integers for Integer).
fn num(v: f64, ty: VarType) -> String {
    match ty {
        VarType::Integer => format!("{}", v.round() as i64),
        VarType::Real => format!("{v:?}"),
    }
}

fn causality(c: Causality) -> &'static str {
    match c {
        Causality::Independent => "independent",
        Causality::Parameter => "parameter",
        Causality::Input => "input",
        Causality::Output => "output",
    }
}

/// Variability: parameters are fixed, integers discrete, reals continuous
/// (co-simulation outputs change only at communication points either way).
fn variability(v: &VarDef) -> &'static str {
    match (v.causality, v.ty) {
        (Causality::Parameter, _) => "fixed",
        (_, VarType::Integer) => "discrete",
        (_, VarType::Real) => "continuous",
    }
}

fn has_start(v: &VarDef) -> bool {
    matches!(v.causality, Causality::Parameter | Causality::Input)
}

/// The XML of `vars` under `header` for `version`.
pub fn model_description(version: FmiVersion, header: &Header, vars: &Variables) -> String {
    let mut x = String::new();
    let e = xml_escape;
    let _ = writeln!(x, r#"<?xml version="1.0" encoding="UTF-8"?>"#);
    let token_attr = match version {
        FmiVersion::V2 => "guid",
        FmiVersion::V3 => "instantiationToken",
    };
    let _ = writeln!(
        x,
        r#"<fmiModelDescription fmiVersion="{}" modelName="{}" {token_attr}="{}" description="{}" generationTool="{}" variableNamingConvention="flat" numberOfEventIndicators="0">"#,
        version.attr(),
        e(&header.model_name),
        e(&header.token),
        e(&header.description),
        e(&header.generation_tool),
    );
    match version {
        FmiVersion::V2 => {
            let _ = writeln!(
                x,
                r#"  <CoSimulation modelIdentifier="{}" canHandleVariableCommunicationStepSize="true" canGetAndSetFMUstate="false" canSerializeFMUstate="false" canNotUseMemoryManagementFunctions="true"/>"#,
                e(&header.model_identifier)
            );
        }
        FmiVersion::V3 => {
            // numberOfEventIndicators is FMI 2 only.
            x = x.replace(r#" numberOfEventIndicators="0""#, "");
            let _ = writeln!(
                x,
                r#"  <CoSimulation modelIdentifier="{}" canHandleVariableCommunicationStepSize="true" fixedInternalStepSize="0.01" canGetAndSetFMUState="false" canSerializeFMUState="false" hasEventMode="false"/>"#,
                e(&header.model_identifier)
            );
        }
    }
    let units = vars.units();
    if !units.is_empty() {
        let _ = writeln!(x, "  <UnitDefinitions>");
        for u in &units {
            let _ = writeln!(x, r#"    <Unit name="{}"/>"#, e(u));
        }
        let _ = writeln!(x, "  </UnitDefinitions>");
    }
    let _ = writeln!(x, r#"  <DefaultExperiment startTime="0.0" stepSize="0.01"/>"#);
    let _ = writeln!(x, "  <ModelVariables>");
    let mut outputs = Vec::new();
    // FMI 2 indices are 1-based positions in ModelVariables; FMI 3 uses value references.
    let mut index = 0usize;
    for (vr, v) in vars.list.iter().enumerate() {
        if version == FmiVersion::V2 && v.causality == Causality::Independent {
            continue;
        }
        index += 1;
        if v.causality == Causality::Output {
            outputs.push((index, vr));
        }
        let common = format!(
            r#"name="{}" valueReference="{vr}" causality="{}" variability="{}" description="{}""#,
            e(&v.name),
            causality(v.causality),
            variability(v),
            e(&v.description),
        );
        let initial = match v.causality {
            Causality::Output => r#" initial="calculated""#,
            Causality::Parameter => r#" initial="exact""#,
            _ => "",
        };
        let mut attrs = String::new();
        if v.ty == VarType::Real && !v.unit.is_empty() {
            let _ = write!(attrs, r#" unit="{}""#, e(&v.unit));
        }
        if let Some((lo, hi)) = v.range {
            let _ = write!(attrs, r#" min="{}" max="{}""#, num(lo, v.ty), num(hi, v.ty));
        }
        if has_start(v) {
            let _ = write!(attrs, r#" start="{}""#, num(v.start, v.ty));
        }
        match version {
            FmiVersion::V2 => {
                let tag = match v.ty {
                    VarType::Real => "Real",
                    VarType::Integer => "Integer",
                };
                let _ = writeln!(x, "    <ScalarVariable {common}{initial}>");
                let _ = writeln!(x, "      <{tag}{attrs}/>");
                let _ = writeln!(x, "    </ScalarVariable>");
            }
            FmiVersion::V3 => {
                let tag = match v.ty {
                    VarType::Real => "Float64",
                    VarType::Integer => "Int32",
                };
                let _ = writeln!(x, "    <{tag} {common}{initial}{attrs}/>");
            }
        }
    }
    let _ = writeln!(x, "  </ModelVariables>");
    let _ = writeln!(x, "  <ModelStructure>");
    match version {
        FmiVersion::V2 => {
            let _ = writeln!(x, "    <Outputs>");
            for (i, _) in &outputs {
                let _ = writeln!(x, r#"      <Unknown index="{i}"/>"#);
            }
            let _ = writeln!(x, "    </Outputs>");
            let _ = writeln!(x, "    <InitialUnknowns>");
            for (i, _) in &outputs {
                let _ = writeln!(x, r#"      <Unknown index="{i}"/>"#);
            }
            let _ = writeln!(x, "    </InitialUnknowns>");
        }
        FmiVersion::V3 => {
            for (_, vr) in &outputs {
                let _ = writeln!(x, r#"    <Output valueReference="{vr}"/>"#);
            }
            for (_, vr) in &outputs {
                let _ = writeln!(x, r#"    <InitialUnknown valueReference="{vr}"/>"#);
            }
        }
    }
    let _ = writeln!(x, "  </ModelStructure>");
    let _ = writeln!(x, "</fmiModelDescription>");
    x
}

/// A GUID-shaped token from the text it identifies (FNV-1a, two seeds):
/// the same export gives the same token.
pub fn token_of(text: &str) -> String {
    let fnv = |seed: u64| {
        let mut h = seed;
        for b in text.bytes() {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
        h
    };
    let (a, b) = (fnv(0xcbf2_9ce4_8422_2325), fnv(0x84222325_cbf29ce4));
    format!(
        "{{{:08x}-{:04x}-{:04x}-{:04x}-{:012x}}}",
        a >> 32,
        (a >> 16) & 0xffff,
        a & 0xffff,
        b >> 48,
        b & 0xffff_ffff_ffff
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use evsil_dbc::network::Side;

    #[test]
    fn tokens_are_stable_and_differ() {
        assert_eq!(token_of("a"), token_of("a"));
        assert_ne!(token_of("a"), token_of("b"));
        assert_eq!(token_of("a").len(), 38);
    }

    #[test]
    fn fmi2_indices_skip_time_and_fmi3_declares_it() {
        let vars = Variables::new(Side::Plant, Vec::new());
        let h = Header {
            model_name: "m".into(),
            model_identifier: "m".into(),
            token: token_of("m"),
            description: "d & <e>".into(),
            generation_tool: "t".into(),
        };
        let v2 = model_description(FmiVersion::V2, &h, &vars);
        assert!(!v2.contains(r#"name="time""#) && v2.contains("d &amp; &lt;e&gt;"));
        let v3 = model_description(FmiVersion::V3, &h, &vars);
        assert!(v3.contains(r#"name="time" valueReference="0" causality="independent""#));
    }
}
