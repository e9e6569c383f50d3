import type { ActionBuilder, ControlState } from "../input/control.ts";
import type { ActionMessage, Frame } from "./protocol.ts";

/** The demonstration of a page without the play page's arbitration controls (a study trial,
 * a shootout): one held action answering each new frame while the player gives input, and
 * one release when they let go. */
export class HoldSender {
  /** Whether the player gave input at the last step. */
  active = false;
  private lastSent = -1;

  constructor(
    private readonly send: (m: ActionMessage) => void,
    private readonly nextSeq: () => number,
  ) {}

  /** A new welcome: the session's frames are answered afresh. */
  restart(): void {
    this.lastSent = -1;
  }

  /** One animation frame. Sends nothing without a frame, an action builder or an open
   * socket; returns whether a held action was sent. */
  step(frame: Frame | null, builder: ActionBuilder | null, open: boolean, c: ControlState, dt: number, nowActive: boolean): boolean {
    let held = false;
    if (frame !== null && builder !== null && open) {
      if (nowActive && frame.frame > this.lastSent) {
        this.send({ type: "action", frame: frame.frame, action: builder.build(c, dt, frame.perception), mode: "hold", hgc: null, seq: this.nextSeq() });
        this.lastSent = frame.frame;
        held = true;
      } else if (!nowActive && this.active) {
        builder.release();
        this.send({ type: "action", frame: frame.frame, action: null, mode: "release", hgc: null, seq: this.nextSeq() });
      }
    }
    this.active = nowActive;
    return held;
  }
}
