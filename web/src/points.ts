// A frame's tracked points drawn over its thumbnail: the points the relative navigator
// tracked the frame by (pose_relative's tracked_px: column, row in the full-resolution
// image), in an SVG laid over the image with the image's own pixel grid as its viewBox, so
// they land where they are whatever size the thumbnail is shown at.

import { svg } from "./dom";

/** Draw `points` (full-resolution pixels) over an image of `cols` × `rows` pixels; none
 * hides the overlay. */
export function drawTrackedPoints(
  target: SVGSVGElement,
  points: readonly (readonly [number, number])[] | undefined,
  cols: number,
  rows: number,
): void {
  target.replaceChildren();
  if (!points || points.length === 0 || !(cols > 0 && rows > 0)) {
    target.setAttribute("data-points", "0");
    target.style.display = "none";
    return;
  }
  // Pixel centres at integers: the image's edges at -0.5 and cols - 0.5.
  target.setAttribute("viewBox", `-0.5 -0.5 ${cols} ${rows}`);
  target.setAttribute("preserveAspectRatio", "xMidYMid meet");
  const r = Math.max(cols, rows) / 160;
  for (const [u, v] of points) {
    target.append(svg("circle", { cx: u, cy: v, r }));
  }
  target.setAttribute("data-points", String(points.length));
  target.style.display = "";
}
