"""A click on a point of a dashboard chart opens its episode.

viser draws Plotly figures but reports no clicks on them. :data:`PLOT_CLICK_JS` (put into the page
with the key guard, :func:`acevis.viewer.page_keys.inject`) watches the page for Plotly charts and,
on a ``plotly_click`` on a point whose ``customdata`` is a string, types that string into the text
box labelled :data:`OPEN_LABEL` (the dashboard's "open episode" box) as a user would (React's
value setter and an ``input`` event), so the click reaches the server as that box's update. Points
without string ``customdata`` do nothing. It counts the clicks it passed on in
``window.acevisPlotClicks`` (tests).
"""

from __future__ import annotations

OPEN_LABEL = "open episode"
"""The label of the text box a click on a chart point types into."""

PLOT_CLICK_JS = (
    "<script>/* acevis: chart clicks open episodes (acevis.viewer.plot_clicks) */(function(){"
    "function box(){var ins=document.querySelectorAll('input');for(var i=0;i<ins.length;i++){var e=ins[i],p=e;"
    "for(var k=0;k<6&&p;k++){p=p.parentElement;if(p&&p.querySelectorAll('input').length===1&&"
    f"p.textContent.trim().indexOf('{OPEN_LABEL}')===0)return e;}}}}return null;}}"
    "function type(v){var e=box();if(!e)return;var set=Object.getOwnPropertyDescriptor("
    "HTMLInputElement.prototype,'value').set;set.call(e,v);e.dispatchEvent(new Event('input',{bubbles:true}));"
    "window.acevisPlotClicks=(window.acevisPlotClicks||0)+1;}"
    "function hook(gd){if(gd.__acevis||typeof gd.on!=='function')return;gd.__acevis=true;"
    "gd.on('plotly_click',function(ev){var p=ev&&ev.points&&ev.points[0];"
    "if(p&&typeof p.customdata==='string')type(p.customdata);});}"
    "new MutationObserver(function(){document.querySelectorAll('.js-plotly-plot').forEach(hook);})"
    ".observe(document.documentElement,{childList:true,subtree:true});})();</script>"
)
"""The script (see module docstring)."""
