// The spec as a form: one labelled input per number, boolean or string of the
// spec, each carrying the JSON Pointer (RFC 6901) of its value, so that the
// API's problem+json errors land next to the field they point at.

// ---------- the OpenAPI document: each field's schema ----------

/** The document the form reads enumerations and help from (set by `useDocument`). */
let documentRoot = null;

/** Reads every field's choices and help from this OpenAPI document from now on. */
export function useDocument(doc) {
  documentRoot = doc;
}

function resolve(schema) {
  while (schema?.$ref) schema = documentRoot.components.schemas[schema.$ref.split("/").pop()];
  return schema;
}

/** The branch of a schema that describes `value`: a tagged union's by its tag, an optional's non-null one. */
function branchFor(schema, value) {
  schema = resolve(schema);
  for (let depth = 0; schema && depth < 8; depth++) {
    const branches = schema.oneOf ?? schema.anyOf;
    if (!branches) return schema;
    const tag = schema.discriminator?.propertyName;
    let next = null;
    if (tag && value && typeof value === "object") {
      const ref = schema.discriminator.mapping?.[value[tag]];
      next = ref ? { $ref: ref } : null;
    }
    next ??= branches.find((b) => resolve(b)?.type !== "null" && !(Array.isArray(resolve(b)?.type) && resolve(b).type.length === 1 && resolve(b).type[0] === "null"));
    // A description on the union itself is kept.
    const chosen = resolve(next);
    schema = chosen && !chosen.description && schema.description ? { ...chosen, description: schema.description } : chosen;
  }
  return schema;
}

/**
 * The schema of the value at `pointer` of a spec (`doc`), walked from the
 * document's `SimulationSpec`: properties, array items (and fixed-length
 * prefixItems), tagged unions by the value's tag. Null when the page has no
 * document or the pointer leaves the schema.
 */
export function schemaAt(doc, pointer) {
  if (!documentRoot) return null;
  let schema = branchFor(documentRoot.components.schemas.SimulationSpec, doc);
  let value = doc;
  for (const raw of pointer.split("/").slice(1)) {
    const key = raw.replaceAll("~1", "/").replaceAll("~0", "~");
    value = value?.[key];
    const property = schema?.properties?.[key];
    const item = Array.isArray(schema?.prefixItems) && /^\d+$/.test(key) ? schema.prefixItems[Number(key)] : schema?.items;
    const next = property ?? (/^\d+$/.test(key) ? item : null);
    if (!next) return null;
    // A property's own description (the field's meaning) wins over its type's.
    const described = next.description;
    schema = branchFor(next, value);
    if (described && schema && schema.description !== described) schema = { ...schema, description: described };
  }
  return schema;
}

/** The first sentence of a description, on one line. */
export function oneLine(description) {
  const text = (description ?? "").replace(/\s+/g, " ").trim();
  const end = text.search(/\.(\s|$)/);
  return end >= 0 ? text.slice(0, end + 1) : text;
}

export function escapePointer(key) {
  return String(key).replaceAll("~", "~0").replaceAll("/", "~1");
}

export function getAt(doc, pointer) {
  if (pointer === "") return doc;
  return pointer.slice(1).split("/").reduce((v, k) => (v == null ? undefined : v[k.replaceAll("~1", "/").replaceAll("~0", "~")]), doc);
}

export function setAt(doc, pointer, value) {
  const keys = pointer.slice(1).split("/").map((k) => k.replaceAll("~1", "/").replaceAll("~0", "~"));
  const last = keys.pop();
  const parent = keys.reduce((v, k) => v[k], doc);
  parent[last] = value;
}

/** Every pointer to a number in `doc`, for the sweep's parameter picker. */
export function numericPointers(doc, prefix = "") {
  if (typeof doc === "number") return [prefix];
  if (doc && typeof doc === "object") {
    return Object.entries(doc).flatMap(([k, v]) => numericPointers(v, `${prefix}/${escapePointer(k)}`));
  }
  return [];
}

function label(pointer) {
  const parts = pointer.split("/").slice(1);
  return parts.slice(-2).join(" ").replaceAll("_", " ");
}

function fieldId(pointer) {
  return "f" + pointer.replace(/[^A-Za-z0-9]/g, "_");
}

function errorSlot(pointer) {
  const span = document.createElement("span");
  span.className = "error";
  span.dataset.errorFor = pointer;
  span.id = fieldId(pointer) + "-error";
  return span;
}

function input(pointer, value, onChange, schema) {
  const key = pointer.split("/").pop();
  const choices = schema?.enum?.filter((c) => typeof c === "string");
  let el;
  if (typeof value === "boolean") {
    el = document.createElement("input");
    el.type = "checkbox";
    el.checked = value;
    el.addEventListener("change", () => onChange(pointer, el.checked));
  } else if (typeof value === "string" && choices?.length && key !== "type" && key !== "model") {
    el = document.createElement("select");
    for (const c of choices) el.add(new Option(c, c, false, c === value));
    el.addEventListener("change", () => onChange(pointer, el.value));
  } else if (typeof value === "string" && value.length > 60) {
    el = document.createElement("textarea");
    el.rows = 4;
    el.value = value;
    el.addEventListener("change", () => onChange(pointer, el.value));
  } else if (typeof value === "string") {
    el = document.createElement("input");
    el.value = value;
    // Tagged-union discriminators are chosen with the pickers above the form.
    el.readOnly = key === "type" || key === "model";
    el.addEventListener("change", () => onChange(pointer, el.value));
  } else {
    el = document.createElement("input");
    el.type = "number";
    el.step = "any";
    el.value = value ?? "";
    el.placeholder = value == null ? "default" : "";
    el.addEventListener("change", () => onChange(pointer, el.value === "" ? null : Number(el.value)));
  }
  el.id = fieldId(pointer);
  el.dataset.pointer = pointer;
  el.setAttribute("aria-describedby", el.id + "-error");
  return el;
}

/** The field's one-line help from the document (its meaning, with its unit where it states one). */
function help(pointer, schema) {
  const text = oneLine(schema?.description);
  if (!text) return null;
  const small = document.createElement("small");
  small.className = "help";
  small.id = fieldId(pointer) + "-help";
  small.textContent = text;
  return small;
}

function leaf(pointer, value, onChange, spec) {
  const div = document.createElement("div");
  div.className = "field";
  const lab = document.createElement("label");
  const schema = schemaAt(spec, pointer);
  const el = input(pointer, value, onChange, schema);
  lab.htmlFor = el.id;
  lab.textContent = label(pointer);
  const note = help(pointer, schema);
  if (note) el.setAttribute("aria-describedby", `${note.id} ${el.id}-error`);
  div.append(lab, el, errorSlot(pointer));
  if (note) div.append(note);
  return div;
}

function numberRow(pointer, values, onChange, spec) {
  const fs = document.createElement("fieldset");
  fs.dataset.pointer = pointer;
  const lg = document.createElement("legend");
  lg.textContent = label(pointer);
  const row = document.createElement("div");
  row.className = "vector";
  values.forEach((v, i) => {
    const el = input(`${pointer}/${i}`, v, onChange);
    el.setAttribute("aria-label", `${label(pointer)} ${i + 1}`);
    row.append(el);
  });
  fs.append(lg, row, errorSlot(pointer));
  const note = help(pointer, schemaAt(spec, pointer));
  if (note) fs.append(note);
  values.forEach((_, i) => fs.append(errorSlot(`${pointer}/${i}`)));
  return fs;
}

function node(pointer, value, onChange, spec) {
  if (Array.isArray(value) && value.length > 0 && value.every((v) => typeof v === "number")) {
    return numberRow(pointer, value, onChange, spec);
  }
  if (value && typeof value === "object") {
    const fs = document.createElement("fieldset");
    fs.dataset.pointer = pointer;
    const lg = document.createElement("legend");
    lg.textContent = label(pointer) || "spec";
    fs.append(lg);
    const entries = Array.isArray(value) ? value.map((v, i) => [i, v]) : Object.entries(value);
    if (entries.length === 0) {
      const none = document.createElement("span");
      none.className = "hint";
      none.textContent = "(none; edit in the JSON below to add)";
      fs.append(none);
    }
    for (const [k, v] of entries) {
      const child = node(`${pointer}/${escapePointer(k)}`, v, onChange, spec);
      if (Array.isArray(value) && REMOVABLE.includes(pointer) && onChange.remove) {
        const remove = document.createElement("button");
        remove.type = "button";
        remove.textContent = "Remove";
        remove.setAttribute("aria-label", `Remove ${label(`${pointer}/${k}`)}`);
        remove.addEventListener("click", () => onChange.remove(pointer, Number(k)));
        child.append(remove);
      }
      fs.append(child);
    }
    fs.append(errorSlot(pointer));
    return fs;
  }
  return leaf(pointer, value, onChange, spec);
}

/** Lists whose items the form can remove one by one. */
const REMOVABLE = ["/disturbances", "/robot/variations"];

/** Top-level sections shown open; the user's choice is kept across re-renders. */
const openSections = new Set(["initial_state", "controller", "simulation"]);

/** Opens a top-level section at the next render (after adding something to it). */
export function openSection(key) {
  openSections.add(key);
}

/**
 * The form's groups, by meaning, in reading order: each has a heading, a line
 * saying what it holds, and the spec's top-level keys it shows. A key in no
 * group (a field added to the spec later) is shown under the last.
 */
const GROUPS = [
  ["Control", "What acts on the arm: the control law and its gains.", ["controller"]],
  ["Task", "What the arm must follow, and where it starts.", ["trajectory", "initial_state"]],
  ["Arm and what is not known of it", "The nominal model the controller uses, the actual arm simulated, payloads and parameter steps; then the torques that disturb it.", ["robot", "disturbances"]],
  ["Simulation", "Time span, integrator, tolerances, torque limit, control period and divergence limit.", ["simulation"]],
  ["Output", "What is recorded and how the metrics are taken; the run's name and labels.", ["record", "metrics", "name", "labels"]],
];

/**
 * Renders `spec` into `form`: the groups of `GROUPS`, each top-level key in
 * them a collapsible section with its one-line help from the document.
 * `onChange(pointer, value)` is called on edits; `onChange.remove(listPointer, index)`,
 * if set, on a list item's Remove button.
 */
export function renderForm(form, spec, onChange) {
  form.replaceChildren();
  const grouped = new Set(GROUPS.flatMap(([, , keys]) => keys));
  const others = Object.keys(spec).filter((k) => !grouped.has(k));
  GROUPS.forEach(([title, words, keys], g) => {
    const present = [...keys, ...(g === GROUPS.length - 1 ? others : [])].filter((k) => k in spec);
    if (!present.length) return;
    const group = document.createElement("section");
    group.className = "form-group";
    group.setAttribute("aria-label", title);
    const heading = Object.assign(document.createElement("h3"), { textContent: title });
    const note = Object.assign(document.createElement("p"), { className: "hint", textContent: words });
    group.append(heading, note);
    for (const key of present) group.append(section(key, spec, onChange));
    form.append(group);
  });
}

/** One top-level key of the spec as a collapsible section (kept open or shut across re-renders). */
function section(key, spec, onChange) {
  const details = document.createElement("details");
  details.dataset.section = key;
  details.open = openSections.has(key);
  details.addEventListener("toggle", () => (details.open ? openSections.add(key) : openSections.delete(key)));
  const summary = document.createElement("summary");
  summary.textContent = key.replaceAll("_", " ");
  details.append(summary);
  const meaning = help(`/${escapePointer(key)}`, schemaAt(spec, `/${escapePointer(key)}`));
  if (meaning) details.append(meaning);
  details.append(node(`/${escapePointer(key)}`, spec[key], onChange, spec));
  return details;
}

/** Clears shown errors. */
export function clearErrors(root) {
  root.querySelectorAll("[data-error-for]").forEach((s) => (s.textContent = ""));
  root.querySelectorAll("[aria-invalid]").forEach((e) => e.removeAttribute("aria-invalid"));
}

/**
 * Shows each problem next to its field: the input with that pointer, or the
 * nearest enclosing section. Returns the problems that found no place.
 */
export function showErrors(root, errors) {
  const unplaced = [];
  for (const { pointer, detail } of errors) {
    let p = pointer;
    let slot = null;
    while (slot === null) {
      slot = root.querySelector(`[data-error-for="${CSS.escape(p)}"]`);
      if (slot || p === "") break;
      p = p.slice(0, p.lastIndexOf("/"));
    }
    if (!slot) {
      unplaced.push({ pointer, detail });
      continue;
    }
    slot.textContent = slot.textContent ? `${slot.textContent}; ${detail}` : detail;
    const field = root.querySelector(`[data-pointer="${CSS.escape(p)}"]`);
    if (field) {
      field.setAttribute("aria-invalid", "true");
      field.closest("details")?.setAttribute("open", "");
    }
  }
  return unplaced;
}
