// The shell's pages beside the runs: each fills its own section of index.html
// (#page-<name>) and is shown when the address's fragment is #<name>.

/** A page: `open` shows it (called each time it is navigated to, with its section and the
 * fragment's other parameters); `close` is called when another view is shown. */
export interface Page {
  readonly title: string;
  open(section: HTMLElement, params: Map<string, string>): Promise<void>;
  close?(): void;
}

/** The pages by the name in the fragment (and in `#page-<name>`). Each page module adds
 * itself here. */
export const PAGES = new Map<string, Page>();
