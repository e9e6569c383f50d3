import { describe, expect, it } from "vitest";
import { cleanMessage, errorKey, fieldErrors, parseIndices } from "../src/admin/study_form.ts";

const KNOWN = new Set(["title", "locations", "locations.indices", "questionnaire", "questionnaire.likert.0", "questionnaire.free_text", "conditions.1", "completion_codes.completed"]);

describe("study form", () => {
  it("reads a fixed list of start locations, leaving a non-number for the server to name", () => {
    expect(parseIndices("4, 7 1;2")).toEqual([4, 7, 1, 2]);
    expect(parseIndices("  ")).toEqual([]);
    const odd = parseIndices("4, x, 2.5");
    expect(odd[0]).toBe(4);
    expect(Number.isNaN(odd[1]) && Number.isNaN(odd[2])).toBe(true);
    expect(JSON.stringify(odd)).toBe("[4,null,null]"); // what the server is sent
  });

  it("puts a 422 message on the most specific field the form has", () => {
    expect(errorKey(["body", "title"], KNOWN)).toBe("title");
    expect(errorKey(["body", "locations"], KNOWN)).toBe("locations");
    expect(errorKey(["body", "locations", "indices", 1], KNOWN)).toBe("locations.indices");
    expect(errorKey(["body", "locations", "seed"], KNOWN)).toBe("locations");
    expect(errorKey(["body", "questionnaire", "likert", 0, "prompt"], KNOWN)).toBe("questionnaire.likert.0");
    expect(errorKey(["body", "questionnaire", "likert", 3, "points"], KNOWN)).toBe("questionnaire");
    expect(errorKey(["body", "conditions", 1, "tau"], KNOWN)).toBe("conditions.1");
    expect(errorKey(["body", "entry_params"], KNOWN)).toBeNull();
    expect(errorKey(["body"], KNOWN)).toBeNull();
  });

  it("splits a 422's detail by field and tells the rest as 'field: message'", () => {
    const detail = [
      { loc: ["body", "locations"], msg: "Value error, start locations are numbered from 1", type: "value_error" },
      { loc: ["body", "questionnaire", "likert", 0, "prompt"], msg: "String should have at least 1 character", type: "string_too_short" },
      { loc: ["body", "entry_params", 0], msg: "bad", type: "value_error" },
      { loc: ["body", "locations", "indices", 0], msg: "Input should be a valid integer", type: "int_type" },
    ];
    const { byKey, rest } = fieldErrors(detail, KNOWN);
    expect(byKey.get("locations")).toEqual(["start locations are numbered from 1"]);
    expect(byKey.get("locations.indices")).toEqual(["Input should be a valid integer"]);
    expect(byKey.get("questionnaire.likert.0")).toEqual(["String should have at least 1 character"]);
    expect(rest).toEqual(["entry_params.0: bad"]);
    expect(fieldErrors("that slug is taken", KNOWN).rest).toEqual(["that slug is taken"]);
    expect(cleanMessage("Assertion error, x")).toBe("x");
  });
});
