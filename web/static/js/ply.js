// A PLY reader for triangle meshes: ascii, binary_little_endian and binary_big_endian, any property order.
// Returns positions, optional vertex colours in [0, 1], and triangle indices (polygons are fanned).

const SCALAR_TYPES = {
  char: ["Int8", 1], int8: ["Int8", 1],
  uchar: ["Uint8", 1], uint8: ["Uint8", 1],
  short: ["Int16", 2], int16: ["Int16", 2],
  ushort: ["Uint16", 2], uint16: ["Uint16", 2],
  int: ["Int32", 4], int32: ["Int32", 4],
  uint: ["Uint32", 4], uint32: ["Uint32", 4],
  float: ["Float32", 4], float32: ["Float32", 4],
  double: ["Float64", 8], float64: ["Float64", 8],
};

function scalarType(name) {
  const type = SCALAR_TYPES[name];
  if (!type) throw new Error(`PLY: unknown property type "${name}"`);
  return type;
}

function parseHeader(bytes) {
  // The header is ASCII and ends with the line "end_header".
  const head = new TextDecoder("ascii").decode(bytes.subarray(0, Math.min(bytes.length, 65536)));
  const end = head.search(/end_header\r?\n/);
  if (!head.startsWith("ply") || end < 0) throw new Error("PLY: not a PLY file (no 'ply' magic or no end_header)");
  const bodyOffset = end + head.slice(end).indexOf("\n") + 1;
  let format = null;
  const elements = [];
  for (const line of head.slice(0, end).split(/\r?\n/)) {
    const words = line.trim().split(/\s+/);
    if (words[0] === "format") format = words[1];
    else if (words[0] === "element") elements.push({ name: words[1], count: parseInt(words[2], 10), properties: [] });
    else if (words[0] === "property") {
      const element = elements[elements.length - 1];
      if (!element) throw new Error("PLY: property before any element");
      if (words[1] === "list") element.properties.push({ name: words[4], countType: scalarType(words[2]), itemType: scalarType(words[3]) });
      else element.properties.push({ name: words[2], type: scalarType(words[1]) });
    }
  }
  if (!["ascii", "binary_little_endian", "binary_big_endian"].includes(format)) throw new Error(`PLY: unsupported format "${format}"`);
  return { format, elements, bodyOffset };
}

// One reader per body format; scalar(type) and count(type) return the next value in file order.
function binaryReader(bytes, offset, littleEndian) {
  const view = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
  let at = offset;
  const read = ([getter, size]) => {
    const value = view[`get${getter}`](at, littleEndian);
    at += size;
    return value;
  };
  return { scalar: read, count: read };
}

function asciiReader(bytes, offset) {
  const tokens = new TextDecoder("ascii").decode(bytes.subarray(offset)).trim().split(/\s+/);
  let at = 0;
  const read = () => {
    if (at >= tokens.length) throw new Error("PLY: ascii body ends early");
    return Number(tokens[at++]);
  };
  return { scalar: read, count: read };
}

/** Parse an ArrayBuffer holding a PLY mesh. */
export function parsePLY(buffer) {
  const bytes = new Uint8Array(buffer);
  const { format, elements, bodyOffset } = parseHeader(bytes);
  const reader = format === "ascii" ? asciiReader(bytes, bodyOffset) : binaryReader(bytes, bodyOffset, format === "binary_little_endian");
  let positions = null, colors = null, colorScale = 1;
  const triangles = [];
  for (const element of elements) {
    const props = element.properties;
    const index = Object.fromEntries(props.map((p, i) => [p.name, i]));
    const isVertex = element.name === "vertex";
    const isFace = element.name === "face";
    if (isVertex) {
      if (!("x" in index && "y" in index && "z" in index)) throw new Error("PLY: vertex element has no x, y, z");
      positions = new Float32Array(element.count * 3);
      if ("red" in index && "green" in index && "blue" in index) {
        colors = new Float32Array(element.count * 3);
        // Integer colours are 0..255; float colours are already in [0, 1].
        colorScale = props[index.red].type[0].startsWith("Float") ? 1 : 1 / 255;
      }
    }
    const faceProp = isFace ? (index.vertex_indices ?? index.vertex_index) : undefined;
    const row = new Array(props.length);
    for (let r = 0; r < element.count; r++) {
      for (let p = 0; p < props.length; p++) {
        const prop = props[p];
        if (prop.countType) {
          const n = reader.count(prop.countType);
          const items = new Array(n);
          for (let k = 0; k < n; k++) items[k] = reader.scalar(prop.itemType);
          row[p] = items;
        } else row[p] = reader.scalar(prop.type);
      }
      if (isVertex) {
        positions[3 * r] = row[index.x];
        positions[3 * r + 1] = row[index.y];
        positions[3 * r + 2] = row[index.z];
        if (colors) {
          colors[3 * r] = row[index.red] * colorScale;
          colors[3 * r + 1] = row[index.green] * colorScale;
          colors[3 * r + 2] = row[index.blue] * colorScale;
        }
      } else if (faceProp !== undefined) {
        const poly = row[faceProp];
        for (let k = 1; k + 1 < poly.length; k++) triangles.push(poly[0], poly[k], poly[k + 1]);
      }
    }
  }
  if (!positions) throw new Error("PLY: no vertex element");
  return { positions, colors, indices: Uint32Array.from(triangles) };
}
