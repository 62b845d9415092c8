//! `dcmg package`: a design file → an FMI 2.0 co-simulation FMU (`<name>.fmu`).
//!
//! The archive holds
//! * `modelDescription.xml` — from the variable table (crate `dcmg-modeldesc`);
//! * `binaries/linux64/dcmg.so` — the shared library of crate `dcmg-fmi`, embedded into
//!   this executable by the root `build.rs` (so packaging needs no other file);
//! * `resources/design.json` — the design in canonical form, which the binary reads at
//!   `fmi2Instantiate` and whose fingerprint is the GUID;
//! * `documentation/index.html` — what the model is, every variable with its unit (from the
//!   same table), the gains, the topology and the certificate.
//!
//! Entries are written in a fixed order with a fixed timestamp, so the same design gives
//! the same archive.

use anyhow::{bail, Context, Result};
use dcmg_fmu::design::Design;
use dcmg_fmu::instance::Instance;
use dcmg_fmu::variables::{Slot, VariableTable};
use std::io::Write;
use std::path::PathBuf;

mod fmu_binary {
    include!(concat!(env!("OUT_DIR"), "/fmu_binary.rs"));
}

#[derive(clap::Args)]
pub struct Args {
    /// The design file (dcmg-design/1 JSON).
    design: PathBuf,
    /// Output FMU (default: `<microgrid name>.fmu` in the current directory).
    #[arg(short, long)]
    output: Option<PathBuf>,
}

/// Escape text for HTML.
fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

fn opt(x: Option<f64>) -> String {
    x.map_or_else(|| "—".to_string(), |v| format!("{v:.6}"))
}

/// The section "Using the FMU in a system" of `documentation/index.html` (README.md has
/// the same advice).
const SYSTEM_GUIDE: &str = "<h2>Using the FMU in a system</h2>
<p><b>Inputs to connect.</b> Per DG: <code>&lt;DG&gt;.load.Y</code> (S, constant-conductance
load; below 0 it is set to 0 with fmi2Warning and one log line), <code>&lt;DG&gt;.load.I</code>
(A) and <code>&lt;DG&gt;.load.P</code> (W): positive values are drawn from the DG's bus,
negative values are injected into it (a PV source, a battery), simulated by the same
equations; <code>&lt;DG&gt;.w_v</code> (A, a current injected into the bus) and
<code>&lt;DG&gt;.w_c</code> (V, in series with the converter); per line <code>&lt;line&gt;.w</code>
(V, in series with the line, positive from <code>from</code> to <code>to</code>). An input
that is not connected keeps its start value: the microgrid file's loads, no disturbance.
NaN or infinite inputs are refused (fmi2Error naming the variable). The certificate covers
the design's load envelope with P &ge; 0 only: <code>envelope.inside</code> says whether
the inputs held over the last step were inside it, and each crossing is one
<code>logEnvelope</code> line.</p>
<p><b>Start state.</b> With <code>init.steady_state = true</code> (the default) the FMU
starts in the DC operating point of the inputs and parameters in effect at
fmi2ExitInitializationMode, so its outputs are flat from t = 0 under constant inputs.
A master that sets the connected inputs before fmi2ExitInitializationMode starts it at
their values; otherwise it starts at the inputs' start values, and the first steps show
the change.
<code>init.steady_state = false</code> starts from <code>V0</code>, <code>I_t0</code>,
<code>I0</code> (a start-up transient).</p>
<p><b>Step size.</b> Inputs are held over each communication step; without constant-power
loads a step is exact for any length, with them the internal error-controlled integrator
reaches t + h exactly. Choose h by how fast the connected inputs change (1 ms resolves
the closed loop's transients; the result then depends on h only through the input hold).
A diverging step is discarded at once (fmi2Discard with the reason logged).</p>
<p><b>Importers.</b> The droop baseline is selected with the Integer parameter
<code>control.mode</code> (1 dissipativity, 2 droop): libcosim and Ecos cannot set
Enumeration variables. libcosim (SSP and OSP system structures) and Ecos (SSP) apply
linear transformations on connections (<code>ssc:LinearTransformation</code>, OSP
<code>LinearTransformation</code> functions) and parameter sets; fmpy.ssp and OMSimulator
silently ignore SSP linear transformations, so scale a signal in the source FMU or in a
gain FMU there. Logging: with loggingOn only the status categories and
<code>logEnvelope</code> are sent, one line per event; <code>logCalls</code> and
<code>logStep</code> only when named in fmi2SetDebugLogging.</p>
";

/// `documentation/index.html`.
pub fn documentation(design: &Design, table: &VariableTable, guid: &str) -> String {
    let m = &design.microgrid;
    let mut h = String::new();
    let mut w = |s: String| h.push_str(&s);
    w(format!(
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>{0} — dcmg FMU</title>\n\
         <style>body{{font-family:sans-serif;max-width:70em;margin:auto;padding:1em}}table{{border-collapse:collapse}}\
         td,th{{border:1px solid #bbb;padding:2px 6px;text-align:left}}code,pre{{background:#f4f4f4}}</style>\n</head>\n<body>\n\
         <h1>{0}: controlled DC microgrid (FMI 2.0 co-simulation)</h1>\n",
        esc(&m.name)
    ));
    w(format!(
        "<p>GUID <code>{}</code>, generated by {}.</p>\n",
        esc(guid),
        esc(dcmg_modeldesc::GENERATION_TOOL)
    ));
    w(format!(
        "<h2>What the model is</h2>\n<p>An islanded DC microgrid of {} distributed generators (DGs) — buck converters \
         with an RLC output filter and a ZIP load at their point of common coupling — and {} RL power lines, under \
         the dissipativity-based distributed controller of its design file: a steady-state input u<sub>S</sub>, a \
         local PI layer u<sub>L</sub> and a consensus layer u<sub>G</sub> on the per-unit currents.</p>\n\
         <pre>\
  C_ti V_i'  = I_ti - I_Li(V_i) - sum_l B_il I_l + w_vi\n\
  L_ti I_ti' = -V_i - R_ti I_ti + u_i + w_ci\n\
       v_i'  = V_i - V_ri                       (held while layers.local is off)\n\
  u_i  = s_S u_iS + s_L u_iL + s_G sum_j k_ij (I_tj/I_rated,j - I_ti/I_rated,i)\n\
  u_iL = kP_i (V_i - V_ri) + kI_i v_i + kC_i (I_ti - I_rated,i I_s)\n\
  u_iS = V_ri + R_ti I_rated,i I_s,   I_rated,i = p_rated,i / v_nominal\n\
  I_Li(V) = Y_Li V + I_Li + P_Li g(V),  g(V) = 1/V above cpl.V_th, V/V_th^2 below\n\
  L_l I_l' = -R_l I_l + sum_i B_il V_i + w_l\n</pre>\n\
         <p>Inputs are held constant over a communication step (zero-order hold). Without constant-power loads \
         the step is the exact matrix exponential of the augmented linear system; with them an error-controlled \
         integrator reaches t + h exactly. Results do not depend on the communication step beyond the hold of the \
         inputs. <code>control.mode = 2</code> replaces the controller by a droop baseline; \
         <code>layers.secondary</code> adds a secondary sharing restoration over the sharing network \
         below.</p>\n",
        m.n_dgs(),
        m.n_lines()
    ));
    w("<h2>Converter limits</h2>\n<p>With <code>limits.enabled</code> (the default) each converter applies \
       0 &le; u_i &le; <code>&lt;DG&gt;.v_in</code> and keeps |I_ti| &le; <code>&lt;DG&gt;.i_max</code>: a command \
       outside [0, v_in] is saturated (<code>&lt;DG&gt;.limit</code> = 1); at its current limit the DG becomes a \
       current source, its converter applying the voltage that holds I_ti at &plusmn;i_max \
       (<code>&lt;DG&gt;.limit</code> = 2). The integrators that reach the command (the local PI, the secondary \
       layer's shift of that DG) track the difference between command and applied voltage (back-calculation), so \
       they do not wind up; droop's restoration runs only while some converter has current headroom. \
       <code>&lt;DG&gt;.u</code> is the applied voltage. <code>limits.enabled = false</code> gives the ideal \
       converters of the paper.</p>\n\
       <p><b>What the certificate covers.</b> The certificate below (and the secondary layer's) is proved for the \
       unlimited closed loop. It holds for the limited model wherever no limit binds, i.e. while \
       <code>&lt;DG&gt;.limit</code> = 0 at every DG, and for the plant data of the design file; the design's own \
       equilibrium is checked to lie within the limits (Theorem 1 refuses one that needs u_S &gt; v_in or \
       I_t &gt; i_max). While a limit binds (start-up from 0 V, overloads, short circuits) the model is a \
       well-posed switched system, and only the certificate with the limits below applies to it.</p>\n"
        .to_string());
    w(limits_certificate(design));

    w("<h2>Topology</h2>\n<table>\n<tr><th>DG</th><th>p_rated (W)</th><th>R_t (Ohm)</th><th>L_t (H)</th><th>C_t (F)</th>\
       <th>load R (Ohm)</th><th>load I (A)</th><th>load P (W)</th><th>v_in (V)</th><th>i_max (A)</th></tr>\n".to_string());
    for (i, d) in m.dgs.iter().enumerate() {
        w(format!(
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>\n",
            esc(&d.id),
            d.p_rated,
            d.r_t,
            d.l_t,
            d.c_t,
            d.load.r.map_or("none".to_string(), |r| r.to_string()),
            d.load.i,
            d.load.p,
            m.v_in(i),
            m.i_max(i)
        ));
    }
    w("</table>\n<table>\n<tr><th>line</th><th>from</th><th>to</th><th>R (Ohm)</th><th>L (H)</th></tr>\n".to_string());
    for l in &m.lines {
        w(format!(
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>\n",
            esc(&l.id),
            esc(&l.from),
            esc(&l.to),
            l.r,
            l.l
        ));
    }
    w(format!(
        "</table>\n<p>v_nominal {} V, admissible band {} … {} V.</p>\n",
        m.v_nominal, m.v_min, m.v_max
    ));

    w(format!(
        "<h2>Design</h2>\n<p>Sharing index I_s = {:.6}. Settings: <code>{}</code>.</p>\n<table>\n\
         <tr><th>DG</th><th>V_ref (V)</th><th>u_S (V)</th><th>I_t at equilibrium (A)</th><th>kP (V/V)</th><th>kI (1/s)</th></tr>\n",
        design.equilibrium.i_s,
        esc(&serde_json::to_string(&design.settings).unwrap_or_default())
    ));
    for (i, d) in m.dgs.iter().enumerate() {
        w(format!(
            "<tr><td>{}</td><td>{:.6}</td><td>{:.6}</td><td>{:.6}</td><td>{:.6}</td><td>{:.6}</td></tr>\n",
            esc(&d.id),
            design.equilibrium.v_ref[i],
            design.equilibrium.u_s[i],
            design.equilibrium.i_t[i],
            design.local[i].kp,
            design.local[i].ki
        ));
    }
    w("</table>\n".to_string());
    if design.distributed.links.is_empty() {
        w("<p>No communication links (consensus gains all zero).</p>\n".to_string());
    } else {
        w("<table>\n<tr><th>link (from → to)</th><th>k_ij (V)</th></tr>\n".to_string());
        for [from, to] in &design.distributed.links {
            let (j, i) = (m.dg_index(from), m.dg_index(to));
            let k = match (i, j) {
                (Some(i), Some(j)) => design.distributed.k[i][j],
                _ => f64::NAN,
            };
            w(format!(
                "<tr><td>{} → {}</td><td>{:.6}</td></tr>\n",
                esc(from),
                esc(to),
                k
            ));
        }
        w("</table>\n".to_string());
    }

    w(sharing_network(design, table));

    let c = &design.certificate;
    w(format!(
        "<h2>Certificate</h2>\n<table>\n<tr><td>holds</td><td><b>{}</b></td></tr>\n\
         <tr><td>performance output</td><td>{}</td></tr>\n\
         <tr><td>γ (certified) / H∞ (computed), performance output</td><td>{} / {}</td></tr>\n\
         <tr><td>γ (certified) / H∞ (computed), all error states</td><td>{} / {}</td></tr>\n\
         <tr><td>largest real part of the closed-loop eigenvalues (1/s)</td><td>{:.6}</td></tr>\n\
         <tr><td>smallest eigenvalue of the certificate matrix</td><td>{}</td></tr>\n\
         <tr><td>slack trace</td><td>{}</td></tr>\n\
         <tr><td>solver</td><td>{} ({}, {:.3} s)</td></tr>\n</table>\n",
        c.holds,
        esc(&c.performance_output),
        opt(c.gamma),
        opt(c.hinf_performance),
        opt(c.gamma_all),
        opt(c.hinf_norm),
        c.max_real_eig,
        opt(c.lmi_min_eig),
        c.slack_trace,
        esc(&design.solver.name),
        esc(&design.solver.status),
        design.solver.seconds
    ));

    w(SYSTEM_GUIDE.to_string());

    w("<h2>Variables</h2>\n<table>\n<tr><th>name</th><th>value reference</th><th>type</th><th>causality</th>\
       <th>variability</th><th>unit</th><th>start</th><th>description</th></tr>\n".to_string());
    for v in table.variables() {
        w(format!(
            "<tr><td><code>{}</code></td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>\n",
            esc(&v.name),
            v.value_reference,
            v.var_type.as_str(),
            v.causality.as_str(),
            v.variability.as_str(),
            v.unit.map_or("", |u| u.name()),
            v.start.map(|s| s.to_string()).unwrap_or_default(),
            esc(&v.description)
        ));
    }
    w("</table>\n<p><code>control.mode</code>: 1 = dissipativity, 2 = droop.</p>\n</body>\n</html>\n".to_string());
    h
}

/// The section "Sharing network": the secondary layer's law and exchange, its links with
/// their gains, and the network's certificates (N−1, delay) when the design has them.
/// The certificate with the converter limits (the design's `limits` block,
/// designer/src/saturation.rs): what it proves, in words and numbers.
fn limits_certificate(design: &Design) -> String {
    let Some(l) = &design.limits else {
        return "<p><b>Certificate with the limits:</b> none in this design.</p>\n".to_string();
    };
    let num = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{v:.3}"));
    let semi = |k: &str| {
        l.region
            .as_ref()
            .and_then(|r| r.min_semi_axis.as_ref())
            .and_then(|m| m.get(k))
            .and_then(|v| v.as_f64())
    };
    format!(
        "<p><b>Certificate with the limits</b> ({}): {}. Method: {}. From every error state in the certified \
         ellipsoid x&#771;<sup>T</sup>Px&#771; &le; 1 (the design file's <code>limits.region.p</code>; it contains \
         every voltage error of 2-norm up to {} V with the other errors 0, every converter-current error up to {} A) \
         the limited loop returns to its equilibrium, voltage saturation binding or not, without reaching a current \
         limit; a constant-current load step of every DG to {} &times; its rating from the steady state, and its \
         release, return to the equilibrium. This covers the primary loop (<code>layers.secondary</code> off, \
         <code>control.mode</code> 1) without disturbances at the design's loads; nothing is proved from states \
         outside the region or once a current limit binds.</p>\n",
        if l.holds { "holds" } else { "does NOT hold" },
        if l.holds { "proved" } else { "not proved" },
        esc(&l.method),
        num(semi("voltage_v")),
        num(semi("current_a")),
        num(l.overload_factor),
    )
}

fn sharing_network(design: &Design, table: &VariableTable) -> String {
    let mut h = String::from(
        "<h2>Sharing network</h2>\n<p>The secondary layer (<code>layers.secondary</code>) is a PI consensus on \
         the per-unit currents y_i = I_ti/I_rated,i over undirected links with gains k_ij = k_ji, kp_ij = kp_ji:</p>\n\
         <pre>\
  e_i   = sum_j s_ij k_ij  (y_i - yhat_j)\n\
  p_i   = sum_j s_ij kp_ij (y_i - yhat_j)\n\
  z_i'  = -e_i,     V*_ri = V_ri + z_i - p_i\n</pre>\n\
         <p>s_ij is the link's input <code>comm.&lt;a&gt;.&lt;b&gt;.up</code> (false: the link carries nothing in \
         either direction). A DG's own y_i enters continuously; yhat_j, what DG j broadcasts \
         (<code>&lt;DG&gt;.y_hat</code>), is sampled every <code>comm.period</code> from the start time \
         (0 = continuous) and arrives <code>comm.delay</code> later (0 = at once), held until the next arrives \
         (before the first, the value at the start time); <code>comm.period = 0</code> with \
         <code>comm.delay &gt; 0</code> is a continuous pure delay. The sampled exchange is simulated exactly \
         (the step is split at the sample and arrival instants), the delayed one on a grid of at most 0.1 ms \
         (fmu/src/model/exchange.rs).</p>\n",
    );
    let Some(s) = &design.secondary else {
        h.push_str(
            "<p>This design carries no <code>secondary</code> block: the layer starts off and, switched on, uses \
             k = 1, k_p = 0.5 on the consensus links (or every pair of DGs joined by a line); there are no \
             <code>comm.&lt;a&gt;.&lt;b&gt;.up</code> inputs.</p>\n",
        );
        return h;
    };
    h.push_str(&format!(
        "<p>{} links{}{}{}; block gains k = {} V/(pu s), k_p = {} V/pu; certificate <b>{}</b> \
         (<code>layers.secondary</code> starts {}).</p>\n\
         <table>\n<tr><th>link</th><th>input</th><th>k_ij (V/(pu s))</th><th>kp_ij (V/pu)</th></tr>\n",
        s.links.len(),
        s.cost.map_or(String::new(), |c| format!(", cost {c}")),
        s.candidates
            .map_or(String::new(), |c| format!(" (chosen from {c} candidates)")),
        s.settling_s
            .map_or(String::new(), |t| format!(", sharing settles in {t:.3} s")),
        s.k,
        s.k_p,
        if s.certificate.holds { "holds" } else { "does not hold" },
        if s.certificate.holds { "on" } else { "off" },
    ));
    for (index, link) in s.links.iter().enumerate() {
        let (k, k_p) = link.gains(s.k, s.k_p);
        let input = table
            .by_slot(Slot::LinkUp(index))
            .map_or_else(String::new, |v| v.name.clone());
        let own = if link.k.is_some() || link.k_p.is_some() {
            " (own)"
        } else {
            ""
        };
        h.push_str(&format!(
            "<tr><td>{} – {}</td><td><code>{}</code></td><td>{k}{own}</td><td>{k_p}{own}</td></tr>\n",
            esc(&link.a),
            esc(&link.b),
            esc(&input)
        ));
    }
    h.push_str("</table>\n");
    if !s.n_minus_1.is_empty() {
        h.push_str("<p><b>N−1.</b> The loop with one link lost:</p>\n<table>\n<tr><th>lost link</th><th>certificate</th></tr>\n");
        for loss in &s.n_minus_1 {
            h.push_str(&format!(
                "<tr><td>{} – {}</td><td>{}</td></tr>\n",
                esc(&loss.lost[0]),
                esc(&loss.lost[1]),
                if loss.holds { "holds" } else { "does not hold" }
            ));
        }
        h.push_str("</table>\n");
    }
    if let Some(d) = &s.delay {
        h.push_str(&format!(
            "<p><b>Delay.</b> The exchange sampled every {} s and received up to τ_max = {} s later: \
             certificate <b>{}</b> ({}). Simulate it with <code>comm.period</code> = {} and \
             <code>comm.delay</code> &le; {}.</p>\n",
            d.period_s,
            d.tau_max_s,
            if d.holds { "holds" } else { "does not hold" },
            esc(&d.method),
            d.period_s,
            d.tau_max_s
        ));
    }
    h
}

pub fn run(args: Args) -> Result<()> {
    let file = args.design.display().to_string();
    let text =
        std::fs::read_to_string(&args.design).with_context(|| format!("{file}: cannot read"))?;
    let design = Design::from_json_str(&text, &file)?;
    // The archive carries the canonical form; the GUID is computed from exactly that text,
    // as the binary does at instantiation.
    let canonical = design.to_json_pretty() + "\n";
    let design = Design::from_json_str(&canonical, &file)?;
    let (xml, guid) = dcmg_modeldesc::model_description_xml(&design).map_err(anyhow::Error::msg)?;
    let binary_guid = Instance::guid_of(&canonical, &file)?;
    if binary_guid != guid {
        bail!("internal error: GUIDs of the XML ({guid}) and of the binary ({binary_guid}) differ");
    }
    let table = VariableTable::from_design(&design)?;
    let html = documentation(&design, &table, &guid);

    let output = args
        .output
        .unwrap_or_else(|| PathBuf::from(format!("{}.fmu", design.microgrid.name)));
    let out_file = std::fs::File::create(&output)
        .with_context(|| format!("{}: cannot create", output.display()))?;
    let mut zip = zip::ZipWriter::new(out_file);
    let options = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Deflated)
        .unix_permissions(0o644);
    let entries: [(&str, &[u8], u32); 4] = [
        ("modelDescription.xml", xml.as_bytes(), 0o644),
        ("binaries/linux64/dcmg.so", fmu_binary::DCMG_SO, 0o755),
        ("resources/design.json", canonical.as_bytes(), 0o644),
        ("documentation/index.html", html.as_bytes(), 0o644),
    ];
    for (name, bytes, mode) in entries {
        zip.start_file(name, options.unix_permissions(mode))
            .with_context(|| format!("{}: cannot add {name}", output.display()))?;
        zip.write_all(bytes)
            .with_context(|| format!("{}: cannot write {name}", output.display()))?;
    }
    zip.finish()
        .with_context(|| format!("{}: cannot finish the archive", output.display()))?;
    eprintln!(
        "wrote {} ({} variables, GUID {guid}, certificate {})",
        output.display(),
        table.variables().len(),
        if design.certificate.holds {
            "holds"
        } else {
            "does not hold"
        }
    );
    Ok(())
}
