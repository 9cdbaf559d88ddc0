// A replay of a run's flight record over the server's WebSocket (src/ilp/ground/shell/
// replay.py): one JSON message per WebSocket message, paced by flight time over the speed,
// then {"kind": "end_of_record"}; the socket stays open after it. The page sends
// {"speed": x}, {"seek_s": t} and {"pause": bool}; the server answers each with a
// replay_state (or an error), so the messages that come between a seek and its answer are
// the old position's and are dropped.

import { replayUrl } from "./api";
import type { Envelope, Shown } from "./messages";
import { isShown } from "./messages";

export interface ReplayEvents {
  message(m: Shown): void;
  /** The record is over (end_of_record). */
  end(): void;
  error(text: string): void;
  /** The replay's state changed. */
  state(state: ReplayState): void;
}

/** idle: no replay yet (or it was stopped); ended: the record's end came. */
export type ReplayState = "idle" | "playing" | "paused" | "ended";

export const SPEEDS = [1, 2, 5, 10, 20, 50, 100] as const;

interface Command {
  speed?: number;
  seek_s?: number;
  pause?: boolean;
}

export class Replay {
  private readonly runId: string;
  private readonly events: ReplayEvents;
  private socket: WebSocket | null = null;
  private speed: number;
  private current: ReplayState = "idle";
  /** Commands waiting for the socket to open. */
  private outbox: Command[] = [];
  /** For each command sent and not yet answered: whether it seeks. */
  private unanswered: boolean[] = [];
  // The replay's clock of flight time: anchorS at the wall time anchorMs, running at speed
  // while playing (the server's clock, as the messages and its replay_state answers set it).
  private anchorS = 0;
  private anchorMs = performance.now();

  constructor(runId: string, speed: number, events: ReplayEvents) {
    this.runId = runId;
    this.speed = speed;
    this.events = events;
  }

  get state(): ReplayState {
    return this.current;
  }

  /** The flight time the replay is at, seconds. */
  clockS(): number {
    if (this.current !== "playing") return this.anchorS;
    return this.anchorS + ((performance.now() - this.anchorMs) / 1000) * this.speed;
  }

  private setClock(tS: number): void {
    this.anchorS = tS;
    this.anchorMs = performance.now();
  }

  /** Play from flight time `fromS`. */
  start(fromS: number): void {
    const t = Math.max(0, fromS);
    this.setClock(t);
    if (this.socket) {
      this.send({ seek_s: t, pause: false });
    } else {
      this.open(t);
    }
    this.setState("playing");
  }

  /** Go on from where the paused replay is. */
  resume(): void {
    this.setClock(this.anchorS);
    this.send({ pause: false });
    this.setState("playing");
  }

  pause(): void {
    this.setClock(this.clockS());
    this.send({ pause: true });
    this.setState("paused");
  }

  setSpeed(speed: number): void {
    this.setClock(this.clockS());
    this.speed = speed;
    this.send({ speed });
  }

  /** Go to flight time `tS`: a playing replay goes on from there; any other waits there. */
  seek(tS: number): void {
    if (!this.socket) return; // the next start begins there
    const t = Math.max(0, tS);
    this.setClock(t);
    if (this.current === "playing") {
      this.send({ seek_s: t });
    } else {
      this.send({ seek_s: t, pause: true });
      this.setState("paused");
    }
  }

  /** End the replay (another run was opened). */
  stop(): void {
    const socket = this.socket;
    this.socket = null;
    this.outbox = [];
    this.unanswered = [];
    if (socket) {
      socket.onopen = null;
      socket.onmessage = null;
      socket.onclose = null;
      socket.close(1000);
    }
    this.setState("idle");
  }

  private open(fromS: number): void {
    const socket = new WebSocket(replayUrl(this.runId, fromS, this.speed));
    this.socket = socket;
    this.outbox = [];
    this.unanswered = [];
    socket.onopen = () => {
      const waiting = this.outbox;
      this.outbox = [];
      for (const command of waiting) this.send(command);
    };
    socket.onmessage = (ev: MessageEvent) => this.receive(String(ev.data));
    socket.onclose = (ev: CloseEvent) => {
      if (socket !== this.socket) return;
      this.socket = null;
      this.setState("idle");
      const why = ev.reason ? `: ${ev.reason}` : "";
      this.events.error(`replay: the connection to the server closed (code ${ev.code}${why})`);
    };
  }

  private receive(text: string): void {
    let data: unknown;
    try {
      data = JSON.parse(text);
    } catch {
      this.events.error("replay: the server sent a message that is not JSON");
      return;
    }
    if (!data || typeof data !== "object" || !("kind" in data)) return;
    const m = data as Envelope;
    if (m.kind === "replay_state" || m.kind === "error") {
      this.unanswered.shift();
      if (m.kind === "replay_state" && !this.unanswered.includes(true)) this.setClock(m.t_s);
      if (m.kind === "error") {
        const error = "error" in data ? String(data.error) : "a command was refused";
        this.events.error(`replay: ${error}`);
      }
      return;
    }
    if (this.unanswered.includes(true)) return; // the old position's, before a seek
    if (m.kind === "end_of_record") {
      this.setClock(this.clockS());
      this.setState("ended");
      this.events.end();
    } else if (isShown(m)) {
      if (m.t_s > this.clockS()) this.setClock(m.t_s);
      this.events.message(m);
    }
  }

  private send(command: Command): void {
    const socket = this.socket;
    if (!socket) return;
    if (socket.readyState === WebSocket.CONNECTING) {
      this.outbox.push(command);
    } else if (socket.readyState === WebSocket.OPEN) {
      this.unanswered.push(command.seek_s !== undefined);
      socket.send(JSON.stringify(command));
    }
  }

  private setState(state: ReplayState): void {
    if (state === this.current) return;
    this.current = state;
    this.events.state(state);
  }
}
