// Preloaded into the browser tests (tests/test_editor.py sets NODE_OPTIONS=--import <this file>) so
// that web/tests/*.test.mjs, written for a server without a token, meet one that has it
// (docs/rig.md, Security):
// - the page is opened at BETWEENER_URL/?token=BETWEENER_TOKEN, as `betweener edit` opens it: the
//   editor takes the token from its address (web/src/api.ts) as a user's browser does;
// - the tests' own REST calls to BETWEENER_URL (node's fetch) carry `Authorization: Bearer`.
// Nothing changes for a test that already sends the token itself.
import { createRequire } from 'node:module';
import { join } from 'node:path';

const BASE = (process.env.BETWEENER_URL ?? '').replace(/\/$/, '');
const TOKEN = process.env.BETWEENER_TOKEN ?? '';

function ours(url) {
  return BASE !== '' && (url === BASE || url.startsWith(BASE + '/') || url.startsWith(BASE + '?'));
}

function withToken(url) {
  const u = new URL(url);
  if (!u.searchParams.has('token')) u.searchParams.set('token', TOKEN);
  return u.toString();
}

if (BASE && TOKEN) {
  const fetch0 = globalThis.fetch;
  globalThis.fetch = (input, init = {}) => {
    const url = typeof input === 'string' ? input : input instanceof URL ? input.href : input.url;
    if (!ours(url)) return fetch0(input, init);
    const headers = new Headers(init.headers ?? (input instanceof Request ? input.headers : undefined));
    if (!headers.has('authorization')) headers.set('authorization', `Bearer ${TOKEN}`);
    return fetch0(input, { ...init, headers });
  };

  // playwright-core (web/node_modules) is CommonJS: the object required here is the one the tests
  // import, so a page they open through it goes to the address with the token
  const require = createRequire(join(process.cwd(), 'package.json'));
  let playwright = null;
  try {
    playwright = require('playwright-core');
  } catch {
    // no playwright here: nothing to open
  }
  const patchPage = (page) => {
    const goto = page.goto.bind(page);
    page.goto = (url, options) => goto(ours(url) ? withToken(url) : url, options);
    return page;
  };
  const patchContext = (context) => {
    const newPage = context.newPage.bind(context);
    context.newPage = async (...a) => patchPage(await newPage(...a));
    return context;
  };
  for (const type of playwright ? [playwright.chromium, playwright.firefox, playwright.webkit] : []) {
    const launch = type.launch.bind(type);
    type.launch = async (...a) => {
      const browser = await launch(...a);
      const newContext = browser.newContext.bind(browser);
      browser.newContext = async (...b) => patchContext(await newContext(...b));
      const newPage = browser.newPage.bind(browser);
      browser.newPage = async (...b) => patchPage(await newPage(...b));
      return browser;
    };
  }
}
