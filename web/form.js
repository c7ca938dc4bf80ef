// The spec as a form: one labelled input per number, boolean or string of the
// spec, each carrying the JSON Pointer (RFC 6901) of its value, so that the
// API's problem+json errors land next to the field they point at.

/** Choices for string fields, by property name. */
const CHOICES = {
  integrator: ["rk4", "euler", "semi_implicit_euler", "dormand_prince45"],
  normalisation: ["global", "per_input", "none"],
  gamma_convention: ["inverse_gain", "rate"],
  acceleration_source: ["previous_sample", "desired"],
  rules: ["single_antecedent", "product_grid"],
  convention: ["standard", "modified"],
  joint: ["revolute", "prismatic"],
};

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

function input(pointer, value, onChange) {
  const key = pointer.split("/").pop();
  let el;
  if (typeof value === "boolean") {
    el = document.createElement("input");
    el.type = "checkbox";
    el.checked = value;
    el.addEventListener("change", () => onChange(pointer, el.checked));
  } else if (typeof value === "string" && CHOICES[key]) {
    el = document.createElement("select");
    for (const c of CHOICES[key]) el.add(new Option(c, c, false, c === value));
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

function leaf(pointer, value, onChange) {
  const div = document.createElement("div");
  div.className = "field";
  const lab = document.createElement("label");
  const el = input(pointer, value, onChange);
  lab.htmlFor = el.id;
  lab.textContent = label(pointer);
  div.append(lab, el, errorSlot(pointer));
  return div;
}

function numberRow(pointer, values, onChange) {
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
  values.forEach((_, i) => fs.append(errorSlot(`${pointer}/${i}`)));
  return fs;
}

function node(pointer, value, onChange) {
  if (Array.isArray(value) && value.length > 0 && value.every((v) => typeof v === "number")) {
    return numberRow(pointer, value, onChange);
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
      const child = node(`${pointer}/${escapePointer(k)}`, v, onChange);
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
  return leaf(pointer, value, onChange);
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
 * Renders `spec` into `form`, one collapsible section per top-level key.
 * `onChange(pointer, value)` is called on edits; `onChange.remove(listPointer, index)`,
 * if set, on a list item's Remove button.
 */
export function renderForm(form, spec, onChange) {
  form.replaceChildren();
  for (const [key, value] of Object.entries(spec)) {
    const details = document.createElement("details");
    details.open = openSections.has(key);
    details.addEventListener("toggle", () => (details.open ? openSections.add(key) : openSections.delete(key)));
    const summary = document.createElement("summary");
    summary.textContent = key.replaceAll("_", " ");
    details.append(summary, node(`/${escapePointer(key)}`, value, onChange));
    form.append(details);
  }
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
