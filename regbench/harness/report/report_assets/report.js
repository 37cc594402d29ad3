// regbench HTML report: sortable tables and the filtered records table. No network, no libraries.
"use strict";

// Compare two sort keys: numbers numerically, text by locale; missing values always last.
function compareKeys(a, b, dir) {
  const missingA = a === null || a === undefined || a === "";
  const missingB = b === null || b === undefined || b === "";
  if (missingA || missingB) return missingA === missingB ? 0 : missingA ? 1 : -1;
  if (typeof a === "number" && typeof b === "number") return dir * (a - b);
  return dir * String(a).localeCompare(String(b), undefined, { numeric: true });
}

function setSortMark(headers, th, dir) {
  headers.forEach((h) => h.removeAttribute("aria-sort"));
  th.setAttribute("aria-sort", dir > 0 ? "ascending" : "descending");
}

// A server-rendered table: each cell's sort key is its data-v (a number where it parses as one).
function makeSortable(table) {
  const headers = Array.from(table.tHead.rows[0].cells);
  headers.forEach((th, col) => {
    th.addEventListener("click", () => {
      const dir = th.getAttribute("aria-sort") === "ascending" ? -1 : 1;
      const body = table.tBodies[0];
      const rows = Array.from(body.rows);
      const key = (row) => {
        const cell = row.cells[col];
        const v = cell.hasAttribute("data-v") ? cell.getAttribute("data-v") : cell.textContent;
        const n = Number(v);
        return v !== "" && Number.isFinite(n) ? n : v;
      };
      rows.sort((r1, r2) => compareKeys(key(r1), key(r2), dir));
      rows.forEach((r) => body.appendChild(r));
      setSortMark(headers, th, dir);
    });
  });
}

function formatValue(v) {
  if (v === null || v === undefined) return "\u2013";
  if (typeof v === "number") return Number.isInteger(v) ? String(v) : Number(v.toPrecision(4)).toString();
  if (v === true) return "yes";
  if (v === false) return "no";
  return String(v);
}

// The records table: rows come from an embedded JSON array; at most `cap` rows are drawn at a time.
function makeRecords(section) {
  const data = JSON.parse(section.querySelector("script[type='application/json']").textContent);
  const columns = data.columns;
  const rows = data.rows; // arrays in column order
  const cap = data.cap;
  const table = section.querySelector("table");
  const input = section.querySelector("input");
  const count = section.querySelector(".count");
  const text = rows.map((r) => r.map(formatValue).join(" ").toLowerCase());
  let order = rows.map((_, i) => i);
  const statusCol = columns.indexOf("status");

  const head = table.createTHead().insertRow();
  const headers = columns.map((c) => {
    const th = document.createElement("th");
    th.textContent = c;
    head.appendChild(th);
    return th;
  });
  const body = table.createTBody();

  function draw() {
    const terms = input.value.toLowerCase().split(/\s+/).filter((t) => t);
    const shown = order.filter((i) => terms.every((t) => text[i].includes(t)));
    body.replaceChildren();
    for (const i of shown.slice(0, cap)) {
      const tr = body.insertRow();
      if (statusCol >= 0) tr.className = String(rows[i][statusCol]);
      rows[i].forEach((v, c) => {
        const td = tr.insertCell();
        if (columns[c] === "render" && v) {
          const a = document.createElement("a");
          a.href = v;
          a.textContent = "view";
          td.appendChild(a);
        } else {
          td.textContent = formatValue(v);
          if (typeof v === "number") td.className = "num";
        }
      });
    }
    const more = shown.length > cap ? ` (the first ${cap} drawn; narrow the filter to see the rest)` : "";
    count.textContent = `${shown.length} of ${rows.length} records${more}`;
  }

  headers.forEach((th, col) => {
    th.addEventListener("click", () => {
      const dir = th.getAttribute("aria-sort") === "ascending" ? -1 : 1;
      order = order.slice().sort((i, j) => compareKeys(rows[i][col], rows[j][col], dir) || i - j);
      setSortMark(headers, th, dir);
      draw();
    });
  });
  input.addEventListener("input", draw);
  draw();
}

document.querySelectorAll("table.sortable").forEach(makeSortable);
document.querySelectorAll("section.records").forEach(makeRecords);
