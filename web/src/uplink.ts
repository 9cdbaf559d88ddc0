// Uplinks to the running flight from any page: find the flight (the fragment's
// `flight=<id>`, else the one the server lists as running or paused), post the uplink, and
// wait for the gondola's ack (POST /api/flights/{id}/uplink; the ack is in the flight's
// commands, src/ilp/ground/shell/flights.py).

import { getJson, postJson } from "./api";

interface FlightCommand {
  command_id: number;
  kind: string;
  accepted: boolean | null;
  reason: string | null;
}

interface FlightState {
  id: string;
  state: string;
  commands: FlightCommand[];
}

/** What became of an uplink: the flight it went to, its command id and the ack (accepted
 * null: no ack within the wait). */
export interface UplinkResult {
  flightId: string;
  commandId: number;
  accepted: boolean | null;
  reason: string | null;
}

/** How long to wait for an ack, milliseconds (the gondola answers between two frames). */
const ACK_WAIT_MS = 60_000;

/** The flight an uplink goes to: `given`, else the one running or paused; null if none. */
export async function runningFlight(given?: string | null): Promise<string | null> {
  if (given) return given;
  const { flights } = await getJson<{ flights: FlightState[] }>("/api/flights");
  return flights.find((f) => f.state === "running" || f.state === "paused")?.id ?? null;
}

/** Send an uplink (its fields, `kind` first) and wait for its ack. */
export async function sendUplink(
  body: Record<string, unknown>,
  flightId: string,
): Promise<UplinkResult> {
  const path = `/api/flights/${encodeURIComponent(flightId)}`;
  const { command_id } = await postJson<{ command_id: number }>(`${path}/uplink`, body);
  const deadline = performance.now() + ACK_WAIT_MS;
  while (performance.now() < deadline) {
    const f = await getJson<FlightState>(path);
    const c = f.commands.find((x) => x.command_id === command_id);
    if (c && c.accepted !== null) {
      return { flightId, commandId: command_id, accepted: c.accepted, reason: c.reason };
    }
    await new Promise((resolve) => setTimeout(resolve, 300));
  }
  return { flightId, commandId: command_id, accepted: null, reason: null };
}

/** An uplink's result in words. */
export function uplinkText(r: UplinkResult): string {
  const sent = `Sent to flight ${r.flightId} (command ${r.commandId})`;
  if (r.accepted === null) return `${sent}; no acknowledgement yet.`;
  return r.accepted
    ? `${sent}: the gondola accepted it.`
    : `${sent}: the gondola refused it: ${r.reason ?? "no reason given"}.`;
}
