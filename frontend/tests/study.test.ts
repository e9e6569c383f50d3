import { describe, expect, it } from "vitest";
import { chooseDevice } from "../src/study/device.ts";
import { parseInline, parseMarkdown } from "../src/study/markdown.ts";
import { comeBack } from "../src/study/pages.ts";

describe("study markdown", () => {
  it("parses blocks and inline markup", () => {
    const blocks = parseMarkdown("# Title\nSome **bold** and *it*\nmore.\n\n- one\n- two `x`\n\n1. first");
    expect(blocks.map((b) => b.kind)).toEqual(["heading", "paragraph", "list", "list"]);
    expect(blocks[1]).toEqual({
      kind: "paragraph",
      children: [
        { kind: "text", text: "Some " },
        { kind: "strong", children: [{ kind: "text", text: "bold" }] },
        { kind: "text", text: " and " },
        { kind: "em", children: [{ kind: "text", text: "it" }] },
        { kind: "text", text: " more." },
      ],
    });
    expect(blocks[3]).toMatchObject({ kind: "list", ordered: true });
  });

  it("keeps HTML as text and drops unsafe links", () => {
    const html = parseInline('<script>alert(1)</script> <img src=x onerror="1">');
    expect(html).toEqual([{ kind: "text", text: '<script>alert(1)</script> <img src=x onerror="1">' }]);
    expect(parseInline("[x](javascript:void)")).toEqual([{ kind: "text", text: "x" }]);
    expect(parseInline("[x](javascript:alert(1))").some((n) => n.kind === "link")).toBe(false);
    expect(parseInline("[x](data:text/html,hi)").some((n) => n.kind === "link")).toBe(false);
    expect(parseInline("[site](https://example.org)")).toEqual([
      { kind: "link", href: "https://example.org", children: [{ kind: "text", text: "site" }] },
    ]);
  });
});

describe("device detection", () => {
  const none = { gamepadConnected: false, coarsePointer: false, finePointer: true, maxTouchPoints: 0 };
  it("prefers a gamepad, then touch without a fine pointer, else the keyboard", () => {
    expect(chooseDevice(none)).toBe("keyboard");
    expect(chooseDevice({ ...none, gamepadConnected: true })).toBe("gamepad");
    expect(chooseDevice({ ...none, coarsePointer: true, finePointer: false, maxTouchPoints: 5 })).toBe("touch");
    expect(chooseDevice({ ...none, maxTouchPoints: 10 })).toBe("keyboard"); // a touch laptop with a mouse
  });
});

describe("come back", () => {
  it("says the server's wait in words a participant reads at a glance", () => {
    expect(comeBack(30)).toBe("Please come back in a minute.");
    expect(comeBack(300)).toBe("Please come back in about 5 minutes.");
    expect(comeBack(600)).toBe("Please come back in about 10 minutes.");
    expect(comeBack(3 * 3600)).toBe("Please come back in about 3 hours.");
  });
});
