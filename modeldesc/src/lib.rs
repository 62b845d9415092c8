//! `modelDescription.xml` (FMI 2.0 co-simulation) as serde types, built from the FMU's
//! variable table ([`dcmg_fmu::variables::VariableTable`]) — the same table that drives
//! get/set in the binary, so the XML cannot drift from what the binary does.
//!
//! What it writes (FMU-INTERFACE.md):
//! * every `CoSimulation` capability flag explicitly;
//! * `UnitDefinitions` with the SI `BaseUnit` exponents of each unit;
//! * no `TypeDefinitions`: the one choice, `control.mode`, is an Integer with `min` and
//!   `max` (libcosim and Ecos cannot set Enumerations);
//! * `LogCategories` of [`dcmg_fmu::instance::LogCategory`];
//! * `DefaultExperiment` 0 … 10 s, step 1e-4 s;
//! * `ModelStructure`: `Outputs` with their true direct feedthrough (FMI 2.0.4 §2.2.8: the
//!   knowns at a communication point are the inputs; voltages and currents are states, so
//!   they depend on no input; `u` depends on the layer switches, which select the terms of
//!   u = s_S u_S + s_L u_L + s_G u_G, and on the link switches `comm.<a>.<b>.up`, which
//!   select the terms of the sharing layer's proportional error in V*_ri); `InitialUnknowns` (outputs and calculated
//!   parameters): the outputs depend on every known (the start state is the steady state of
//!   all inputs and parameters, or the initial values), `u_S` on its reference and I_s.

use dcmg_fmu::design::Design;
use dcmg_fmu::instance::LogCategory;
use dcmg_fmu::variables::{format_real, Causality, Slot, Unit, VarType, Variable, VariableTable};
use serde::Serialize;

/// Why the XML could not be written.
#[derive(Debug, thiserror::Error)]
pub enum ModelDescError {
    #[error("cannot serialise modelDescription.xml: {0}")]
    Serialize(#[from] quick_xml::SeError),
}

#[derive(Debug, Serialize)]
#[serde(rename = "fmiModelDescription")]
pub struct FmiModelDescription {
    #[serde(rename = "@fmiVersion")]
    pub fmi_version: String,
    #[serde(rename = "@modelName")]
    pub model_name: String,
    #[serde(rename = "@guid")]
    pub guid: String,
    #[serde(rename = "@description")]
    pub description: String,
    #[serde(rename = "@version")]
    pub version: String,
    #[serde(rename = "@generationTool")]
    pub generation_tool: String,
    #[serde(rename = "@variableNamingConvention")]
    pub variable_naming_convention: String,
    #[serde(rename = "@numberOfEventIndicators")]
    pub number_of_event_indicators: u32,
    #[serde(rename = "CoSimulation")]
    pub co_simulation: CoSimulation,
    #[serde(rename = "UnitDefinitions")]
    pub unit_definitions: UnitDefinitions,
    #[serde(rename = "LogCategories")]
    pub log_categories: LogCategories,
    #[serde(rename = "DefaultExperiment")]
    pub default_experiment: DefaultExperiment,
    #[serde(rename = "ModelVariables")]
    pub model_variables: ModelVariables,
    #[serde(rename = "ModelStructure")]
    pub model_structure: ModelStructure,
}

/// The `CoSimulation` element with every capability flag written out.
#[derive(Debug, Serialize)]
pub struct CoSimulation {
    #[serde(rename = "@modelIdentifier")]
    pub model_identifier: String,
    #[serde(rename = "@needsExecutionTool")]
    pub needs_execution_tool: bool,
    #[serde(rename = "@canHandleVariableCommunicationStepSize")]
    pub can_handle_variable_communication_step_size: bool,
    #[serde(rename = "@canInterpolateInputs")]
    pub can_interpolate_inputs: bool,
    #[serde(rename = "@maxOutputDerivativeOrder")]
    pub max_output_derivative_order: u32,
    #[serde(rename = "@canRunAsynchronuously")]
    pub can_run_asynchronuously: bool,
    #[serde(rename = "@canBeInstantiatedOnlyOncePerProcess")]
    pub can_be_instantiated_only_once_per_process: bool,
    #[serde(rename = "@canNotUseMemoryManagementFunctions")]
    pub can_not_use_memory_management_functions: bool,
    #[serde(rename = "@canGetAndSetFMUstate")]
    pub can_get_and_set_fmu_state: bool,
    #[serde(rename = "@canSerializeFMUstate")]
    pub can_serialize_fmu_state: bool,
    #[serde(rename = "@providesDirectionalDerivative")]
    pub provides_directional_derivative: bool,
}

#[derive(Debug, Serialize)]
pub struct UnitDefinitions {
    #[serde(rename = "Unit")]
    pub units: Vec<UnitDef>,
}

#[derive(Debug, Serialize)]
pub struct UnitDef {
    #[serde(rename = "@name")]
    pub name: String,
    #[serde(rename = "BaseUnit")]
    pub base_unit: BaseUnit,
}

/// SI exponents; zero exponents are left out (their default is 0).
#[derive(Debug, Serialize)]
pub struct BaseUnit {
    #[serde(rename = "@kg", skip_serializing_if = "Option::is_none")]
    pub kg: Option<i8>,
    #[serde(rename = "@m", skip_serializing_if = "Option::is_none")]
    pub m: Option<i8>,
    #[serde(rename = "@s", skip_serializing_if = "Option::is_none")]
    pub s: Option<i8>,
    #[serde(rename = "@A", skip_serializing_if = "Option::is_none")]
    pub a: Option<i8>,
}

#[derive(Debug, Serialize)]
pub struct LogCategories {
    #[serde(rename = "Category")]
    pub categories: Vec<Category>,
}

#[derive(Debug, Serialize)]
pub struct Category {
    #[serde(rename = "@name")]
    pub name: String,
    #[serde(rename = "@description")]
    pub description: String,
}

#[derive(Debug, Serialize)]
pub struct DefaultExperiment {
    #[serde(rename = "@startTime")]
    pub start_time: String,
    #[serde(rename = "@stopTime")]
    pub stop_time: String,
    #[serde(rename = "@stepSize")]
    pub step_size: String,
}

#[derive(Debug, Serialize)]
pub struct ModelVariables {
    #[serde(rename = "ScalarVariable")]
    pub variables: Vec<ScalarVariable>,
}

#[derive(Debug, Serialize)]
pub struct ScalarVariable {
    #[serde(rename = "@name")]
    pub name: String,
    #[serde(rename = "@valueReference")]
    pub value_reference: u32,
    #[serde(rename = "@description")]
    pub description: String,
    #[serde(rename = "@causality")]
    pub causality: String,
    #[serde(rename = "@variability")]
    pub variability: String,
    #[serde(rename = "@initial", skip_serializing_if = "Option::is_none")]
    pub initial: Option<String>,
    #[serde(rename = "$value")]
    pub value: TypedValue,
}

/// The type element of a ScalarVariable.
#[derive(Debug, Serialize)]
pub enum TypedValue {
    Real {
        #[serde(rename = "@unit", skip_serializing_if = "Option::is_none")]
        unit: Option<String>,
        #[serde(rename = "@min", skip_serializing_if = "Option::is_none")]
        min: Option<String>,
        #[serde(rename = "@max", skip_serializing_if = "Option::is_none")]
        max: Option<String>,
        #[serde(rename = "@start", skip_serializing_if = "Option::is_none")]
        start: Option<String>,
    },
    Integer {
        #[serde(rename = "@min", skip_serializing_if = "Option::is_none")]
        min: Option<String>,
        #[serde(rename = "@max", skip_serializing_if = "Option::is_none")]
        max: Option<String>,
        #[serde(rename = "@start", skip_serializing_if = "Option::is_none")]
        start: Option<String>,
    },
    Boolean {
        #[serde(rename = "@start", skip_serializing_if = "Option::is_none")]
        start: Option<String>,
    },
    String {
        #[serde(rename = "@start", skip_serializing_if = "Option::is_none")]
        start: Option<String>,
    },
}

#[derive(Debug, Serialize)]
pub struct ModelStructure {
    #[serde(rename = "Outputs")]
    pub outputs: Unknowns,
    #[serde(rename = "InitialUnknowns")]
    pub initial_unknowns: Unknowns,
}

#[derive(Debug, Serialize)]
pub struct Unknowns {
    #[serde(rename = "Unknown")]
    pub unknowns: Vec<Unknown>,
}

#[derive(Debug, Serialize)]
pub struct Unknown {
    /// 1-based position in ModelVariables.
    #[serde(rename = "@index")]
    pub index: usize,
    /// `None`: depends on every known (attribute absent). `Some("")`: on none.
    #[serde(rename = "@dependencies", skip_serializing_if = "Option::is_none")]
    pub dependencies: Option<String>,
}

/// The generation tool written into the XML.
pub const GENERATION_TOOL: &str = concat!("dcmg ", env!("CARGO_PKG_VERSION"));

fn index_of(var: &Variable) -> usize {
    var.value_reference as usize + 1
}

fn join(indices: impl IntoIterator<Item = usize>) -> String {
    let mut v: Vec<usize> = indices.into_iter().collect();
    v.sort_unstable();
    v.dedup();
    v.iter().map(usize::to_string).collect::<Vec<_>>().join(" ")
}

/// Direct feedthrough of an output at a communication point (knowns: the inputs).
fn output_dependencies(table: &VariableTable, var: &Variable) -> String {
    match var.slot {
        // the layers switch the command's terms, the link switches the sharing layer's
        // proportional term (V*_ri); w_c enters the voltage that holds the current limit
        Slot::U(i) | Slot::Limit(i) => join(
            table
                .variables()
                .iter()
                .filter(|v| {
                    matches!(v.slot, Slot::Layer(_) | Slot::LinkUp(_)) || v.slot == Slot::Wc(i)
                })
                .map(index_of),
        ),
        _ => String::new(),
    }
}

/// Dependencies of an initial unknown on the knowns of initialization mode (inputs and
/// `initial="exact"` parameters); `None` = all of them. The start state is the steady
/// state of every input and parameter (`init.steady_state`, default true), so every output
/// depends on all of them; `u_S` only on its reference and the sharing index.
fn initial_dependencies(table: &VariableTable, var: &Variable) -> Option<String> {
    match var.slot {
        Slot::US(i) => Some(join(
            table
                .variables()
                .iter()
                .filter(|v| v.slot == Slot::VRef(i) || v.slot == Slot::Is)
                .map(index_of),
        )),
        _ => None,
    }
}

impl FmiModelDescription {
    /// The model description of the FMU built from `design`.
    pub fn new(design: &Design, table: &VariableTable, guid: &str) -> Self {
        let m = &design.microgrid;
        let variables = table.variables();
        let model_variables = variables
            .iter()
            .map(|v| {
                let start = v.start.map(|s| s.to_string());
                let value = match v.var_type {
                    VarType::Real => TypedValue::Real {
                        unit: v.unit.map(|u| u.name().to_string()),
                        min: v.min.map(format_real),
                        max: v.max.map(format_real),
                        start,
                    },
                    VarType::Integer => TypedValue::Integer {
                        min: v.min.map(|x| format!("{}", x as i64)),
                        max: v.max.map(|x| format!("{}", x as i64)),
                        start,
                    },
                    VarType::Boolean => TypedValue::Boolean { start },
                    VarType::String => TypedValue::String { start },
                };
                ScalarVariable {
                    name: v.name.clone(),
                    value_reference: v.value_reference,
                    description: v.description.clone(),
                    causality: v.causality.as_str().to_string(),
                    variability: v.variability.as_str().to_string(),
                    initial: v.initial.map(|i| i.as_str().to_string()),
                    value,
                }
            })
            .collect();
        let outputs = variables
            .iter()
            .filter(|v| v.causality == Causality::Output)
            .map(|v| Unknown {
                index: index_of(v),
                dependencies: Some(output_dependencies(table, v)),
            })
            .collect();
        let initial_unknowns = variables
            .iter()
            .filter(|v| {
                v.causality == Causality::Output || v.causality == Causality::CalculatedParameter
            })
            .map(|v| Unknown {
                index: index_of(v),
                dependencies: initial_dependencies(table, v),
            })
            .collect();
        let base = |u: Unit| {
            let e = u.base();
            let nz = |x: i8| (x != 0).then_some(x);
            BaseUnit {
                kg: nz(e[0]),
                m: nz(e[1]),
                s: nz(e[2]),
                a: nz(e[3]),
            }
        };
        FmiModelDescription {
            fmi_version: "2.0".into(),
            model_name: m.name.clone(),
            guid: guid.to_string(),
            description: format!(
                "Controlled DC microgrid {} ({} DGs, {} lines): buck converters with RLC filters, ZIP loads, RL lines, and the dissipativity-based distributed controller of the design (certificate {})",
                m.name,
                m.n_dgs(),
                m.n_lines(),
                if design.certificate.holds { "holds" } else { "does not hold" }
            ),
            version: env!("CARGO_PKG_VERSION").into(),
            generation_tool: GENERATION_TOOL.into(),
            variable_naming_convention: "structured".into(),
            number_of_event_indicators: 0,
            co_simulation: CoSimulation {
                model_identifier: "dcmg".into(),
                needs_execution_tool: false,
                can_handle_variable_communication_step_size: true,
                can_interpolate_inputs: false,
                max_output_derivative_order: 0,
                can_run_asynchronuously: false,
                can_be_instantiated_only_once_per_process: false,
                can_not_use_memory_management_functions: true,
                can_get_and_set_fmu_state: true,
                can_serialize_fmu_state: true,
                provides_directional_derivative: false,
            },
            unit_definitions: UnitDefinitions {
                units: Unit::ALL
                    .iter()
                    .map(|u| UnitDef {
                        name: u.name().to_string(),
                        base_unit: base(*u),
                    })
                    .collect(),
            },
            log_categories: LogCategories {
                categories: LogCategory::ALL
                    .iter()
                    .map(|c| Category {
                        name: c.name().into(),
                        description: c.description().into(),
                    })
                    .collect(),
            },
            default_experiment: DefaultExperiment {
                start_time: "0".into(),
                stop_time: "10".into(),
                step_size: "1e-4".into(),
            },
            model_variables: ModelVariables {
                variables: model_variables,
            },
            model_structure: ModelStructure {
                outputs: Unknowns { unknowns: outputs },
                initial_unknowns: Unknowns {
                    unknowns: initial_unknowns,
                },
            },
        }
    }

    /// The XML text, with declaration, indented by two spaces.
    pub fn to_xml(&self) -> Result<String, ModelDescError> {
        let mut text = String::from("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n");
        let mut ser = quick_xml::se::Serializer::new(&mut text);
        ser.indent(' ', 2);
        self.serialize(ser)?;
        text.push('\n');
        Ok(text)
    }
}

/// Everything `dcmg package` needs from a design file's text: the model description XML
/// and the GUID (the same the binary recomputes at instantiation).
pub fn model_description_xml(design: &Design) -> Result<(String, String), String> {
    let table = VariableTable::from_design(design).map_err(|e| e.to_string())?;
    let guid = dcmg_fmu::variables::guid(&table, design);
    let xml = FmiModelDescription::new(design, &table, &guid)
        .to_xml()
        .map_err(|e| e.to_string())?;
    Ok((xml, guid))
}

#[cfg(test)]
mod tests {
    use super::*;
    use quick_xml::events::Event;
    use std::collections::HashMap;

    fn design() -> Design {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/paper-4dg.json");
        let microgrid = dcmg_fmu::Microgrid::from_path(&path).unwrap();
        let mut d = dcmg_designer::baseline::local_only(&microgrid, &Default::default()).unwrap();
        // a sharing network on the lines: one `comm.<a>.<b>.up` input per link
        let links: Vec<[String; 2]> = microgrid
            .lines
            .iter()
            .map(|l| [l.from.clone(), l.to.clone()])
            .collect();
        d.secondary = Some(
            dcmg_fmu::design::Secondary::from_value(
                serde_json::json!({"k": 1.0, "k_p": 0.5, "links": links,
                                   "certificate": {"holds": false, "box": null}}),
                "secondary",
            )
            .unwrap(),
        );
        d
    }

    /// (element name, attributes) of every start/empty element, in document order.
    fn elements(xml: &str) -> Vec<(String, HashMap<String, String>)> {
        let mut reader = quick_xml::Reader::from_str(xml);
        let mut out = Vec::new();
        loop {
            match reader.read_event().expect("well-formed XML") {
                Event::Start(e) | Event::Empty(e) => {
                    let attrs = e
                        .attributes()
                        .map(|a| {
                            let a = a.unwrap();
                            (
                                a.key.as_ref().to_string(),
                                a.normalized_value(quick_xml::XmlVersion::Implicit1_0)
                                    .unwrap()
                                    .into_owned(),
                            )
                        })
                        .collect();
                    out.push((e.name().as_ref().to_string(), attrs));
                }
                Event::Eof => break,
                _ => {}
            }
        }
        out
    }

    #[test]
    fn the_xml_follows_the_table() {
        let design = design();
        let (xml, guid) = model_description_xml(&design).unwrap();
        let (again, _) = model_description_xml(&design).unwrap();
        assert_eq!(xml, again, "deterministic");
        let table = VariableTable::from_design(&design).unwrap();
        let els = elements(&xml);
        assert_eq!(els[0].0, "fmiModelDescription");
        assert_eq!(els[0].1["guid"], guid);
        let vars: Vec<_> = els.iter().filter(|e| e.0 == "ScalarVariable").collect();
        assert_eq!(vars.len(), table.variables().len());
        for (v, e) in table.variables().iter().zip(&vars) {
            assert_eq!(e.1["name"], v.name);
            assert_eq!(e.1["valueReference"], v.value_reference.to_string());
            assert_eq!(e.1["causality"], v.causality.as_str());
        }
        // Outputs: one Unknown per output, in order; u depends exactly on the layer inputs.
        let pos = els.iter().position(|e| e.0 == "Outputs").unwrap();
        let init = els.iter().position(|e| e.0 == "InitialUnknowns").unwrap();
        let outputs: Vec<_> = els[pos..init].iter().filter(|e| e.0 == "Unknown").collect();
        let declared: Vec<_> = table
            .variables()
            .iter()
            .filter(|v| v.causality == Causality::Output)
            .collect();
        assert_eq!(outputs.len(), declared.len());
        for (u, v) in outputs.iter().zip(&declared) {
            assert_eq!(u.1["index"], (v.value_reference + 1).to_string());
            let deps: Vec<&Variable> = u.1["dependencies"]
                .split_whitespace()
                .map(|i| &table.variables()[i.parse::<usize>().unwrap() - 1])
                .collect();
            if let Slot::U(i) | Slot::Limit(i) = v.slot {
                let links = table
                    .variables()
                    .iter()
                    .filter(|v| matches!(v.slot, Slot::LinkUp(_)))
                    .count();
                assert_eq!(deps.len(), 5 + links, "{}", v.name);
                assert!(deps.iter().all(|d| d.causality == Causality::Input
                    && (d.var_type == VarType::Boolean || d.slot == Slot::Wc(i))));
            } else {
                assert!(
                    deps.is_empty(),
                    "{} is a state: no direct feedthrough",
                    v.name
                );
            }
        }
        // InitialUnknowns: outputs and calculated parameters; dependencies are knowns.
        let initial: Vec<_> = els[init..].iter().filter(|e| e.0 == "Unknown").collect();
        let n_calc = table
            .variables()
            .iter()
            .filter(|v| v.causality == Causality::CalculatedParameter)
            .count();
        assert_eq!(initial.len(), declared.len() + n_calc);
        for u in initial {
            if let Some(deps) = u.1.get("dependencies") {
                for i in deps.split_whitespace() {
                    let d = &table.variables()[i.parse::<usize>().unwrap() - 1];
                    assert!(
                        d.causality == Causality::Input
                            || (d.causality == Causality::Parameter
                                && d.initial == Some(dcmg_fmu::variables::Initial::Exact)),
                        "{} is not a known of initialization mode",
                        d.name
                    );
                }
            }
        }
        // control.mode is an Integer 1 … 2 (no Enumeration, no TypeDefinitions)
        let mode = vars
            .iter()
            .position(|e| e.1["name"] == "control.mode")
            .unwrap();
        let at = els
            .iter()
            .position(|e| std::ptr::eq(e, vars[mode]))
            .unwrap();
        assert_eq!(els[at + 1].0, "Integer");
        assert_eq!(
            (
                els[at + 1].1["min"].as_str(),
                els[at + 1].1["max"].as_str(),
                els[at + 1].1["start"].as_str()
            ),
            ("1", "2", "1")
        );
        assert!(els
            .iter()
            .all(|e| e.0 != "TypeDefinitions" && e.0 != "Enumeration"));
        // Every unit used is defined.
        let defined: Vec<&str> = els
            .iter()
            .filter(|e| e.0 == "Unit")
            .map(|e| e.1["name"].as_str())
            .collect();
        for e in els.iter().filter(|e| e.0 == "Real") {
            if let Some(unit) = e.1.get("unit") {
                assert!(defined.contains(&unit.as_str()), "{unit}");
            }
        }
    }
}
