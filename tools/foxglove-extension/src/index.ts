import { ExtensionContext } from "@foxglove/extension";

import { CONVERTERS } from "./converters";

/** Registers harvest's message converters: labelled clouds and the obstacle map's cells draw in the 3-D panel,
 * frames in Image panels. */
export function activate(extensionContext: ExtensionContext): void {
  for (const c of CONVERTERS) {
    extensionContext.registerMessageConverter({
      fromSchemaName: c.fromSchemaName,
      toSchemaName: c.toSchemaName,
      converter: (msg: unknown) => c.converter(msg as Record<string, unknown>),
    });
  }
}
