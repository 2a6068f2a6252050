// Fixed-capacity ring buffers for live plots, no allocation per sample.
// Each column is stored twice (at i and i + capacity) so the last n samples are always one
// contiguous Float64Array view: view(k) is a subarray, not a copy.

export class RingColumns {
  /** @param {number} capacity samples kept @param {string[]} names column names */
  constructor(capacity, names) {
    this.capacity = capacity;
    this.names = names;
    this.cols = names.map(() => new Float64Array(2 * capacity));
    this.index = Object.fromEntries(names.map((n, i) => [n, i]));
    this.head = 0;   // next write position in [0, capacity)
    this.length = 0;
  }

  /** Append one row (array of numbers in column order; null/undefined → NaN). */
  push(row) {
    const h = this.head;
    const c = this.capacity;
    for (let i = 0; i < this.cols.length; i++) {
      const v = row[i];
      const x = v == null ? NaN : v;
      this.cols[i][h] = x;
      this.cols[i][h + c] = x;
    }
    this.head = (h + 1) % c;
    if (this.length < c) this.length++;
  }

  /** Contiguous view of one column, oldest first. */
  view(name) {
    const i = typeof name === "number" ? name : this.index[name];
    const start = this.length < this.capacity ? 0 : this.head;
    return this.cols[i].subarray(start, start + this.length);
  }

  last(name) {
    if (this.length === 0) return NaN;
    const i = this.index[name];
    return this.cols[i][(this.head - 1 + this.capacity) % this.capacity];
  }

  clear() {
    this.head = 0;
    this.length = 0;
  }
}
