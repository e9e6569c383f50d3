// A small, safe Markdown for the researcher's consent text and instructions: paragraphs,
// headings (#, ##, ###), lists (-, *, 1.), **bold**, *italic* / _italic_, `code` and
// [links](https://…). It parses to a plain tree (testable without a DOM) and builds DOM
// nodes from it with text nodes only: no HTML in the text is ever interpreted, and a
// link is kept only for http(s) and mailto addresses.

export type Inline =
  | { kind: "text"; text: string }
  | { kind: "strong" | "em"; children: Inline[] }
  | { kind: "code"; text: string }
  | { kind: "link"; href: string; children: Inline[] };

export type Block =
  | { kind: "heading"; level: 1 | 2 | 3; children: Inline[] }
  | { kind: "paragraph"; children: Inline[] }
  | { kind: "list"; ordered: boolean; items: Inline[][] };

const SAFE_HREF = /^(https?:\/\/|mailto:)/i;

/** Inline markup of one run of text. */
export function parseInline(text: string): Inline[] {
  const out: Inline[] = [];
  let plain = "";
  const flush = (): void => {
    if (plain !== "") out.push({ kind: "text", text: plain });
    plain = "";
  };
  let i = 0;
  while (i < text.length) {
    const rest = text.slice(i);
    let m: RegExpMatchArray | null;
    if ((m = rest.match(/^`([^`]+)`/))) {
      flush();
      out.push({ kind: "code", text: m[1] });
    } else if ((m = rest.match(/^\*\*(.+?)\*\*/))) {
      flush();
      out.push({ kind: "strong", children: parseInline(m[1]) });
    } else if ((m = rest.match(/^\*([^*\s][^*]*?)\*/)) || (m = rest.match(/^_([^_\s][^_]*?)_/))) {
      flush();
      out.push({ kind: "em", children: parseInline(m[1]) });
    } else if ((m = rest.match(/^\[([^\]]+)\]\(([^)\s]+)\)/))) {
      flush();
      if (SAFE_HREF.test(m[2])) out.push({ kind: "link", href: m[2], children: parseInline(m[1]) });
      else out.push(...parseInline(m[1])); // an unsafe address keeps its words only
    } else {
      plain += text[i];
      i += 1;
      continue;
    }
    i += m[0].length;
  }
  flush();
  return out;
}

/** Blocks of a Markdown text (blank lines separate paragraphs; lines join with a space). */
export function parseMarkdown(src: string): Block[] {
  const blocks: Block[] = [];
  let para: string[] = [];
  let list: { ordered: boolean; items: string[] } | null = null;
  const endPara = (): void => {
    if (para.length > 0) blocks.push({ kind: "paragraph", children: parseInline(para.join(" ")) });
    para = [];
  };
  const endList = (): void => {
    if (list !== null) blocks.push({ kind: "list", ordered: list.ordered, items: list.items.map(parseInline) });
    list = null;
  };
  for (const raw of src.replace(/\r\n?/g, "\n").split("\n")) {
    const line = raw.trim();
    let m: RegExpMatchArray | null;
    if (line === "") {
      endPara();
      endList();
    } else if ((m = line.match(/^(#{1,3})\s+(.*)$/))) {
      endPara();
      endList();
      blocks.push({ kind: "heading", level: m[1].length as 1 | 2 | 3, children: parseInline(m[2]) });
    } else if ((m = line.match(/^([-*]|\d+[.)])\s+(.*)$/))) {
      endPara();
      const ordered = /^\d/.test(m[1]);
      if (list !== null && list.ordered !== ordered) endList();
      if (list === null) list = { ordered, items: [] };
      list.items.push(m[2]);
    } else if (list !== null && raw.startsWith("  ")) {
      list.items[list.items.length - 1] += ` ${line}`; // a continued list item
    } else {
      endList();
      para.push(line);
    }
  }
  endPara();
  endList();
  return blocks;
}

function inlineNodes(items: Inline[]): Node[] {
  return items.map((n) => {
    switch (n.kind) {
      case "text":
        return document.createTextNode(n.text);
      case "code": {
        const c = document.createElement("code");
        c.textContent = n.text;
        return c;
      }
      case "link": {
        const a = document.createElement("a");
        a.href = n.href;
        a.target = "_blank";
        a.rel = "noopener noreferrer";
        a.append(...inlineNodes(n.children));
        return a;
      }
      default: {
        const e = document.createElement(n.kind);
        e.append(...inlineNodes(n.children));
        return e;
      }
    }
  });
}

/** The DOM of a Markdown text, in a ``div.markdown``. */
export function renderMarkdown(src: string): HTMLElement {
  const root = document.createElement("div");
  root.className = "markdown";
  for (const b of parseMarkdown(src)) {
    if (b.kind === "list") {
      const l = document.createElement(b.ordered ? "ol" : "ul");
      for (const item of b.items) {
        const li = document.createElement("li");
        li.append(...inlineNodes(item));
        l.append(li);
      }
      root.append(l);
    } else {
      // headings inside a page section start at h3
      const e = document.createElement(b.kind === "heading" ? (`h${b.level + 2}` as "h3") : "p");
      e.append(...inlineNodes(b.children));
      root.append(e);
    }
  }
  return root;
}
