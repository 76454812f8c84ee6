// Validates Prometheus Operator resources (PodMonitor, PrometheusRule) for deploy/check.sh.
//
//   node validate-crds.mjs < resources.json      # [{"file": "...", "resource": {...}}, ...]
//
// kubernetes-validate has no schemas for custom resources, so these two kinds are checked here with
// the validators of @kubernetes-models/prometheus-operator (generated from the operator's Go API
// types: field types, enums, required fields, patterns). Those validators accept unknown fields, so
// every key is also looked up among the property names the package declares (its .d.ts files): a
// misspelt field is caught, a real field put at the wrong level is not.
// check.sh runs a copy placed in target/deploy-node, beside the node_modules that npm ci made.
import { readFileSync, readdirSync } from "node:fs";
import { dirname, join } from "node:path";
import { fileURLToPath } from "node:url";
import { PodMonitor } from "@kubernetes-models/prometheus-operator/monitoring.coreos.com/v1/PodMonitor";
import { PrometheusRule } from "@kubernetes-models/prometheus-operator/monitoring.coreos.com/v1/PrometheusRule";

const models = { "monitoring.coreos.com/v1 PodMonitor": PodMonitor, "monitoring.coreos.com/v1 PrometheusRule": PrometheusRule };

// Property names declared by the operator types and by apimachinery's ObjectMeta/LabelSelector.
const declared = new Set();
function collect(dir) {
  for (const entry of readdirSync(dir, { withFileTypes: true })) {
    const path = join(dir, entry.name);
    if (entry.isDirectory()) collect(path);
    else if (entry.name.endsWith(".d.ts")) {
      for (const m of readFileSync(path, "utf8").matchAll(/^\s*"([A-Za-z0-9_$-]+)"\??:/gm)) declared.add(m[1]);
    }
  }
}
const modules = join(dirname(fileURLToPath(import.meta.url)), "node_modules", "@kubernetes-models");
collect(join(modules, "prometheus-operator", "monitoring.coreos.com", "v1"));
collect(join(modules, "apimachinery", "apis", "meta", "v1"));
if (declared.size < 100) throw new Error(`only ${declared.size} property names found: package layout changed?`);

// Maps whose keys are free-form (label names, annotation names).
const freeForm = new Set(["labels", "annotations", "matchLabels"]);
function unknownKeys(value, path, out) {
  if (Array.isArray(value)) value.forEach((v, i) => unknownKeys(v, `${path}[${i}]`, out));
  else if (value && typeof value === "object") {
    for (const [k, v] of Object.entries(value)) {
      if (!declared.has(k)) out.push(`${path}.${k}`);
      if (!freeForm.has(k)) unknownKeys(v, `${path}.${k}`, out);
    }
  }
}

const input = JSON.parse(readFileSync(0, "utf8"));
let failures = 0;
for (const { file, resource } of input) {
  const key = `${resource.apiVersion} ${resource.kind}`;
  const Model = models[key];
  const name = `${file} ${resource.kind}/${resource.metadata?.name}`;
  if (!Model) {
    console.log(`ERROR ${name}: no validator for ${key}`);
    failures++;
    continue;
  }
  const problems = [];
  try {
    new Model(resource).validate();
  } catch (e) {
    problems.push(e.message);
  }
  const unknown = [];
  unknownKeys(resource.spec, "spec", unknown);
  if (unknown.length) problems.push(`fields no ${resource.kind} type declares: ${unknown.join(", ")}`);
  if (problems.length) {
    console.log(`ERROR ${name}: ${problems.join("; ")}`);
    failures++;
  } else {
    console.log(`INFO ${name} valid (prometheus-operator API types, ${declared.size} known field names)`);
  }
}
process.exit(failures ? 1 : 0);
