import { afterAll, describe, expect, it, vi } from "vitest";
import {
  cleanMessage, crowdFields, ENTRY_PRESETS, errorKey, fieldErrors, fromLocalInput, inMinutes,
  parseIndices, parseLearnerParams, parseParams, toLocalInput, toMinutes, withPreset, type CrowdInputs,
} from "../src/admin/study_form.ts";

// The researcher's clock for the window's conversions: a zone with a half-hour offset and
// no daylight saving (UTC+05:30), so local and UTC differ in the hour and the minute.
vi.stubEnv("TZ", "Asia/Kolkata");
afterAll(() => vi.unstubAllEnvs());

const BLANK: CrowdInputs = { opensAt: "", closesAt: "", extraTrials: "1", entryParams: "", minActiveShare: "", abandonMinutes: "" };

const KNOWN = new Set(["title", "locations", "locations.indices", "questionnaire", "questionnaire.likert.0", "questionnaire.free_text", "conditions.1", "completion_codes.completed"]);

describe("study form", () => {
  it("reads a condition's learner settings as a JSON object, blank as the defaults", () => {
    expect(parseLearnerParams("  ")).toEqual({ params: {} });
    expect(parseLearnerParams('{"w": 0.8, "consolidation": {"stay": 0.9}}')).toEqual({ params: { w: 0.8, consolidation: { stay: 0.9 } } });
    for (const bad of ['{"w": 0.8,', "w=0.8", "[1, 2]", "3", "null", '"w"']) {
      const out = parseLearnerParams(bad);
      expect("error" in out && out.error.startsWith("learner settings:")).toBe(true);
    }
  });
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

  it("sends the window as aware UTC instants of the researcher's local times, blank as no bound", () => {
    expect(fromLocalInput("2027-01-05T09:30")).toBe("2027-01-05T04:00:00.000Z");
    expect(fromLocalInput("  ")).toBeNull();
    expect(fromLocalInput("soon")).toBe("soon"); // the server's 422 names the field
    expect(toLocalInput("2027-01-05T04:00:00Z")).toBe("2027-01-05T09:30");
    expect(toLocalInput("2027-01-04T20:45:10Z")).toBe("2027-01-05T02:15"); // the next local day
    expect(toLocalInput(null)).toBe("");
    const made = crowdFields({ ...BLANK, opensAt: "2027-01-05T09:30", closesAt: "2027-01-12T18:00" });
    expect(made.opens_at).toBe("2027-01-05T04:00:00.000Z");
    expect(made.closes_at).toBe("2027-01-12T12:30:00.000Z");
    expect(crowdFields(BLANK)).toMatchObject({ opens_at: null, closes_at: null }); // no window
  });

  it("clears an edited study's window with null and keeps a bound it left alone as saved", () => {
    const was = { opens_at: "2027-01-05T04:00:30Z", closes_at: "2027-01-12T12:30:00Z", abandon_after_seconds: 1800 };
    // the edit form shows what was saved, to the minute; left alone it is sent as it was
    const shown = { ...BLANK, opensAt: toLocalInput(was.opens_at), closesAt: toLocalInput(was.closes_at) };
    expect(shown.opensAt).toBe("2027-01-05T09:30");
    expect(crowdFields(shown, was)).toMatchObject({ opens_at: "2027-01-05T04:00:30Z", closes_at: "2027-01-12T12:30:00Z" });
    // cleared: an explicit null (the server's CLEARABLE), not a missing key
    const cleared = crowdFields({ ...shown, opensAt: "", closesAt: "" }, was);
    expect("opens_at" in cleared && cleared.opens_at === null).toBe(true);
    expect("closes_at" in cleared && cleared.closes_at === null).toBe(true);
    // moved: the new local time
    expect(crowdFields({ ...shown, opensAt: "2027-01-06T09:30" }, was).opens_at).toBe("2027-01-06T04:00:00.000Z");
  });

  it("reads the entry parameters and adds Prolific's and MTurk's names", () => {
    expect(parseParams("PROLIFIC_PID, STUDY_ID SESSION_ID;;PROLIFIC_PID")).toEqual(["PROLIFIC_PID", "STUDY_ID", "SESSION_ID"]);
    expect(parseParams(" ")).toEqual([]);
    expect(withPreset("", ENTRY_PRESETS.prolific)).toBe("PROLIFIC_PID, STUDY_ID, SESSION_ID");
    expect(withPreset("", ENTRY_PRESETS.mturk)).toBe("workerId, assignmentId, hitId, turkSubmitTo");
    // a custom name stays, and a second click adds nothing twice
    const text = withPreset(withPreset("cohort", ENTRY_PRESETS.prolific), ENTRY_PRESETS.prolific);
    expect(text).toBe("cohort, PROLIFIC_PID, STUDY_ID, SESSION_ID");
    expect(crowdFields({ ...BLANK, entryParams: text }).entry_params).toEqual(["cohort", "PROLIFIC_PID", "STUDY_ID", "SESSION_ID"]);
    expect(crowdFields({ ...BLANK, entryParams: "bad-name x" }).entry_params).toEqual(["bad-name", "x"]); // the server names it
    expect(crowdFields(BLANK).entry_params).toEqual([]); // an edit that empties the field clears the list
  });

  it("sends the completion rule, the timeout (minutes → seconds) and extra trials only when filled in", () => {
    const blank = crowdFields({ ...BLANK, extraTrials: "" });
    for (const k of ["min_active_share", "abandon_after_seconds", "extra_trials"]) expect(k in blank).toBe(false);
    // an edit's blank is "unchanged", never a null (a 422 for these)
    const was = { opens_at: null, closes_at: null, abandon_after_seconds: 1800 };
    expect("min_active_share" in crowdFields(BLANK, was)).toBe(false);
    expect("abandon_after_seconds" in crowdFields(BLANK, was)).toBe(false);
    expect(crowdFields({ ...BLANK, extraTrials: "2", minActiveShare: "0.25", abandonMinutes: "45" })).toMatchObject({
      extra_trials: 2, min_active_share: 0.25, abandon_after_seconds: 2700,
    });
    expect(crowdFields({ ...BLANK, minActiveShare: "0" }).min_active_share).toBe(0); // 0 is a value, not blank
    expect(crowdFields({ ...BLANK, abandonMinutes: "1.5" }).abandon_after_seconds).toBe(90);
    expect(crowdFields({ ...BLANK, abandonMinutes: "1.1" }).abandon_after_seconds).toBe(66); // not 66.00000000000001
    // an edit shows 100 s as 1.67 minutes; left alone it stays 100 s, changed it is the new value
    const odd = { opens_at: null, closes_at: null, abandon_after_seconds: 100 };
    expect(toMinutes(100)).toBe("1.67");
    expect(crowdFields({ ...BLANK, abandonMinutes: toMinutes(100) }, odd).abandon_after_seconds).toBe(100);
    expect(crowdFields({ ...BLANK, abandonMinutes: "2" }, odd).abandon_after_seconds).toBe(120);
  });

  it("tells the timeout's bounds in minutes, as the field asks", () => {
    expect(inMinutes("Input should be greater than or equal to 60")).toBe("Input should be greater than or equal to 1 minute");
    expect(inMinutes("Input should be less than or equal to 604800")).toBe("Input should be less than or equal to 10080 minutes");
    expect(inMinutes("Input should be a valid number")).toBe("Input should be a valid number");
  });
});
